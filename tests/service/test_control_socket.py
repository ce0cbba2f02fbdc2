"""The control socket server on a real Unix socket: permissions, peer credentials, malformed requests."""

import grp
import json
import os
import shutil
import socket
import stat
import subprocess
import tempfile

import pytest

from gimbal_ctl.service.server import ControlServer, ControlSocketError, peer_allowed

NOBODY_PYTHON = "/usr/bin/python3"  # the venv's interpreter lives under /root, which nobody cannot read


def echo(obj):
    if obj == {"cmd": "boom"}:
        raise RuntimeError("handler bug")
    return {"ok": obj.get("cmd") == "ping", "echo": obj}


@pytest.fixture
def world_dir():
    """A directory others may traverse (pytest's tmp_path is 0700 up the tree), removed afterwards."""
    path = tempfile.mkdtemp(prefix="gimbal-ctl-test-", dir="/tmp")
    os.chmod(path, 0o711)
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def server(world_dir):
    srv = ControlServer(os.path.join(world_dir, "control.sock"), grp.getgrgid(os.getgid()).gr_name, 1024, echo)
    srv.start()
    yield srv
    srv.close()


def connect(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(10)
    s.connect(path)
    return s, s.makefile("rb")


def test_socket_file_mode_and_group(server):
    st = os.stat(server.path)
    assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660 and st.st_gid == os.getgid()


def test_requests_and_malformed_lines_get_replies_and_the_connection_survives(server):
    s, f = connect(server.path)
    lines = [b'{"cmd": "ping"}', b"not json", b"\xff\xfe", b"[1, 2]", b'{"cmd": "boom"}', b"", b'{"cmd": "ping"}']
    s.sendall(b"\n".join(lines) + b"\n")
    replies = [json.loads(f.readline()) for _ in lines]
    assert replies[0] == {"ok": True, "echo": {"cmd": "ping"}}
    assert "expected one JSON object per line" in replies[1]["error"]
    assert "expected one JSON object per line" in replies[2]["error"]
    assert replies[3]["ok"] is False  # the handler judged it
    assert replies[4] == {"ok": False, "error": "internal error: RuntimeError: handler bug"}
    assert replies[5]["ok"] is False
    assert replies[6]["ok"] is True
    s.close()


def test_over_long_request_is_refused_and_discarded_up_to_its_newline(server):
    s, f = connect(server.path)
    s.sendall(b"x" * 5000 + b"\n" + b'{"cmd": "ping"}\n')
    first = json.loads(f.readline())
    assert first == {"ok": False, "error": "request longer than 1024 bytes"}
    assert json.loads(f.readline())["ok"] is True
    s.close()


def test_a_second_daemon_on_the_same_socket_is_refused(server):
    with pytest.raises(ControlSocketError, match="another gimbal-ctl daemon is running"):
        ControlServer(server.path, grp.getgrgid(os.getgid()).gr_name, 1024, echo)


def test_stale_socket_is_replaced_and_bad_settings_are_named(tmp_path):
    path = tmp_path / "c.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()  # a socket file nobody listens on
    srv = ControlServer(str(path), grp.getgrgid(os.getgid()).gr_name, 1024, echo)
    srv.close()
    with pytest.raises(ControlSocketError, match=r"control\.group: the group 'no-such-group-x' does not exist"):
        ControlServer(str(path), "no-such-group-x", 1024, echo)
    with pytest.raises(ControlSocketError, match=r"directory .* does not exist"):
        ControlServer(str(tmp_path / "missing" / "c.sock"), "root", 1024, echo)


def test_peer_rule():
    nobody_gid = 65534
    assert peer_allowed(0, 12345, 4242) and peer_allowed(os.geteuid(), 1, 4242)
    assert peer_allowed(65534, 4242, 4242)  # primary group matches
    assert not peer_allowed(65534, nobody_gid, 4242)


CLIENT = """
import socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.settimeout(10)
try:
    s.connect(sys.argv[1])
except PermissionError:
    print("EACCES"); sys.exit(0)
print(s.makefile("rb").readline().decode().strip())  # a refused peer is told at once, unasked
"""


def run_as_nobody(path):
    if os.geteuid() != 0:
        pytest.skip("needs root to run a client as the user nobody")
    if not os.path.exists(NOBODY_PYTHON):
        pytest.skip(f"{NOBODY_PYTHON} (an interpreter nobody may execute) is missing")
    out = subprocess.run([NOBODY_PYTHON, "-c", CLIENT, path], user="nobody", group="nogroup", extra_groups=[],
                         capture_output=True, text=True, timeout=30, check=True)
    return out.stdout.strip()


def test_user_outside_the_group_cannot_open_the_socket(server):
    assert run_as_nobody(server.path) == "EACCES"  # mode 0660: the kernel refuses


def test_peer_credentials_are_checked_even_if_the_file_mode_is_opened_up(server):
    os.chmod(server.path, 0o666)  # a mistake by an administrator: the daemon still refuses the peer
    reply = json.loads(run_as_nobody(server.path))
    assert reply["ok"] is False and reply["error"].startswith("permission denied: uid 65534")
    assert server.refused_peers == 1
    s, f = connect(server.path)  # and keeps serving members
    s.sendall(b'{"cmd": "ping"}\n')
    assert json.loads(f.readline())["ok"] is True
    s.close()
