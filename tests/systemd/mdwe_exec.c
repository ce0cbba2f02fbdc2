/*
 * mdwe_exec PROGRAM [ARGS...]: run PROGRAM under the seccomp filter that systemd installs for
 * MemoryDenyWriteExecute=yes (systemd.exec(5), x86-64): mmap() with PROT_WRITE|PROT_EXEC,
 * mprotect()/pkey_mprotect() with PROT_EXEC and shmat() with SHM_EXEC fail with EPERM.
 * Used by tests/systemd/test_units.py to check that the daemon's Python stack runs under it.
 */
#include <errno.h>
#include <linux/audit.h>
#include <linux/filter.h>
#include <linux/seccomp.h>
#include <stddef.h>
#include <stdio.h>
#include <sys/prctl.h>
#include <sys/syscall.h>
#include <unistd.h>

#define ARG2 (offsetof(struct seccomp_data, args) + 2 * sizeof(__u64))
#define DENY BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ERRNO | (EPERM & SECCOMP_RET_DATA))
#define ALLOW BPF_STMT(BPF_RET | BPF_K, SECCOMP_RET_ALLOW)
#define PROT_WRITE_EXEC 6 /* PROT_WRITE | PROT_EXEC */
#define PROT_EXEC_BIT 4
#define SHM_EXEC_BIT 0100000

int main(int argc, char **argv) {
    struct sock_filter filter[] = {
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, arch)),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, AUDIT_ARCH_X86_64, 1, 0),
        ALLOW,
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, offsetof(struct seccomp_data, nr)),
        /* mmap: deny PROT_WRITE and PROT_EXEC together */
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_mmap, 0, 5),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, ARG2),
        BPF_STMT(BPF_ALU | BPF_AND | BPF_K, PROT_WRITE_EXEC),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, PROT_WRITE_EXEC, 0, 1),
        DENY,
        ALLOW,
        /* mprotect, pkey_mprotect: deny PROT_EXEC */
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_mprotect, 1, 0),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_pkey_mprotect, 0, 5),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, ARG2),
        BPF_STMT(BPF_ALU | BPF_AND | BPF_K, PROT_EXEC_BIT),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, PROT_EXEC_BIT, 0, 1),
        DENY,
        ALLOW,
        /* shmat: deny SHM_EXEC */
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, __NR_shmat, 0, 5),
        BPF_STMT(BPF_LD | BPF_W | BPF_ABS, ARG2),
        BPF_STMT(BPF_ALU | BPF_AND | BPF_K, SHM_EXEC_BIT),
        BPF_JUMP(BPF_JMP | BPF_JEQ | BPF_K, SHM_EXEC_BIT, 0, 1),
        DENY,
        ALLOW,
        ALLOW,
    };
    struct sock_fprog program = {.len = sizeof filter / sizeof filter[0], .filter = filter};
    if (argc < 2) {
        fprintf(stderr, "usage: %s PROGRAM [ARGS...]\n", argv[0]);
        return 2;
    }
    if (prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0 || prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, &program) != 0) {
        perror("seccomp");
        return 2;
    }
    execv(argv[1], argv + 1);
    perror("execv");
    return 127;
}
