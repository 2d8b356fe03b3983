# Station image built from nothing but local files: no base image is pulled.
#
# The build context is assembled by docker/build.sh under target/docker-context:
#   rootfs/usr/local/bin/{master-station,slave-station}   release binaries (debug info stripped)
#   rootfs/lib/x86_64-linux-gnu/*.so*, rootfs/lib64/ld-linux-x86-64.so.2
#                                                          the shared libraries `ldd` lists
#   rootfs/etc/nsswitch.conf                               "hosts: files dns"
#   rootfs/tmp                                             empty, mode 1777
#
# /etc/resolv.conf, /etc/hosts and /etc/hostname are injected by Docker at run time; on a
# user-defined network resolv.conf points at the embedded DNS (127.0.0.11), which resolves
# the compose service names (`tcp/slave:7447`). glibc >= 2.34 has the `files` and `dns` NSS
# back ends built into libc.so.6, so no libnss_*.so is needed.
FROM scratch
COPY rootfs/ /
ENV PATH=/usr/local/bin
WORKDIR /out
# No ENTRYPOINT on purpose: the service's command names the binary.
CMD ["/usr/local/bin/slave-station", "--help"]
