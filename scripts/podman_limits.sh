# Sourced by scripts/image.sh and scripts/image_check.sh: the limits every podman container
# of theirs asks for. podman's defaults are above what this machine lets a container set
# (runc's setrlimit fails with EPERM: open files past the hard limit of 20000, processes
# somewhere past 20000 of a hard 96356): the shell's open-files limit, and 4096 processes,
# plenty for the service.
ULIMITS=(--ulimit "nofile=$(ulimit -Hn):$(ulimit -Hn)" --ulimit nproc=4096:4096)
