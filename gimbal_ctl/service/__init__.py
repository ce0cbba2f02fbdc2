"""The controller daemon ``gimbal-ctl serve`` and its clients; one job per module:

- ``config``: the YAML configuration, validated (errors name file, key, expectation).
- ``bus``: the python-can bus adapter (opens with backoff off the loop thread, never raises).
- ``feedback``: decoding received frames, counter/CRC rejection, the latest state per axis.
- ``timing``: the fixed-rate ticker (deadline sleep + busy-wait) and latency histograms.
- ``reference``: setpoints, constant rates and spline trajectories ``(Rd(t), w_d(t))``.
- ``loop``: the control cycle and the state machine.
- ``requests``: the control-socket request schema and validation.
- ``server``: the Unix control socket (permissions, peer credentials, limits), in its own thread.
- ``client``: the socket client and the status formatter; ``commands``: the CLI commands.
- ``recorder``: ``--record``, every frame through python-can's logger.
- ``logs``: journald-friendly logging; ``sdnotify``: the sd_notify client; ``daemon``: the wiring.
"""
