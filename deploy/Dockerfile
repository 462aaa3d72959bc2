# Images of the trigrasp grasp service, one target per kind of host (`--target`):
#
#   cpu       the native CPU backend only: the binary, the C runtime it links (glibc, libgcc_s:
#             what `ldd` lists), the shipped weights, a non-root user; FROM scratch, no shell,
#             no package manager, no Vulkan loader (the cpu backend never opens one).
#   gpu       the WGSL kernels on an NVIDIA GPU: Debian with the Vulkan loader (libvulkan1) and
#             nothing else; the NVIDIA container toolkit mounts the driver and its Vulkan ICD at
#             run time because NVIDIA_DRIVER_CAPABILITIES includes "graphics" (set below).
#   software  the WGSL kernels on Mesa's software Vulkan adapter (lavapipe): the gpu image's
#             packages plus mesa-vulkan-drivers, for checking the GPU path on any host; not for
#             serving.
#
# The binary is built on the host (`cargo build --release`) and copied in with the shipped
# weights: deploy/build-image.sh assembles the build context (trigrasp, weights/), builds each
# target with `podman build --isolation=chroot` on a base made locally with debootstrap
# (BASE=localhost/trigrasp-base:bookworm-slim) and passes the OCI labels' values as build
# arguments (version, revision, source, created, the weights' model id and sha256). With a
# registry at hand, the default base works too.
ARG BASE=docker.io/library/debian:bookworm-slim

# The cpu image's root filesystem, collected on the Debian base: the binary's shared libraries
# as ldd resolves them (the binary links nothing outside glibc and libgcc_s), the dynamic
# loader at the path the ELF header names, a passwd/group entry for the user, an empty /tmp.
# No CA certificates: the service makes no outgoing connections.
FROM ${BASE} AS cpu-rootfs
COPY trigrasp /rootfs/usr/local/bin/trigrasp
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
RUN libs=$(ldd /rootfs/usr/local/bin/trigrasp | awk '$2 == "=>" && $3 ~ /^\// {print $3} $1 ~ /^\// {print $1}') \
    && for lib in $libs; do install -D -m 0755 "$(readlink -f "$lib")" "/rootfs$lib"; done \
    && test -x /rootfs/lib64/ld-linux-x86-64.so.2 \
    && mkdir -p /rootfs/etc /rootfs/tmp /rootfs/opt/trigrasp \
    && chmod 1777 /rootfs/tmp \
    && echo 'trigrasp:x:10001:10001:trigrasp:/nonexistent:/sbin/nologin' >/rootfs/etc/passwd \
    && echo 'trigrasp:x:10001:' >/rootfs/etc/group \
    && echo "cpu image libraries: $libs"

FROM scratch AS cpu
COPY --from=cpu-rootfs /rootfs/ /
COPY weights/ /opt/trigrasp/weights/
WORKDIR /opt/trigrasp
ENV TRIGRASP_ADDR=0.0.0.0:8080 \
    TRIGRASP_WEIGHTS=/opt/trigrasp/weights/gnac-mbv2.safetensors \
    TRIGRASP_BACKEND=cpu \
    TRIGRASP_PRECISION=auto \
    TRIGRASP_LOG_FORMAT=json
USER 10001:10001
EXPOSE 8080
STOPSIGNAL SIGTERM
# For docker and compose (Kubernetes uses its own probes; podman keeps this only with
# `--format docker`, which build-image.sh uses). No shell here: the binary asks /health/ready.
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
  CMD ["/usr/local/bin/trigrasp", "probe"]
ENTRYPOINT ["/usr/local/bin/trigrasp"]
CMD ["serve"]
# The OCI labels (deploy/build-image.sh passes the values, and the same facts as
# build-info.json, whose content also keys the layer cache: podman reuses a cached LABEL layer
# whatever the build arguments); last, so that new values do not invalidate the layers above.
COPY build-info.json /opt/trigrasp/build-info.json
ARG VERSION=unknown REVISION=unknown SOURCE=unknown CREATED=unknown MODEL_ID=unknown \
    WEIGHTS_SHA256=unknown
LABEL org.opencontainers.image.title="trigrasp" \
      org.opencontainers.image.description="Three-finger grasp detection (GNAC) over HTTP" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.source="${SOURCE}" \
      org.opencontainers.image.created="${CREATED}" \
      io.trigrasp.model-id="${MODEL_ID}" \
      io.trigrasp.weights-sha256="${WEIGHTS_SHA256}" \
      io.trigrasp.target="cpu"

# Debian with the Vulkan loader and the user: the gpu and software images' common part. The
# packages come before the binary in every chain, so a new binary reuses their cached layers.
FROM ${BASE} AS vulkan
# Versions come from the base's suite (bookworm); pinning them would break on every point release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libvulkan1 \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb \
    && groupadd --system --gid 10001 trigrasp \
    && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin trigrasp

# NVIDIA: run with the container toolkit (`docker run --gpus all`, podman `--device
# nvidia.com/gpu=all`, Kubernetes runtimeClassName nvidia). "graphics" in the capabilities is
# what makes the toolkit mount the driver's Vulkan ICD (nvidia_icd.json) and libraries; with
# "compute,utility" alone the loader finds no GPU. TRIGRASP_BACKEND=gpu: no GPU, no start
# (rather than a silent fall-back to the CPU).
FROM vulkan AS gpu
COPY trigrasp /usr/local/bin/trigrasp
COPY weights/ /opt/trigrasp/weights/
WORKDIR /opt/trigrasp
ENV TRIGRASP_ADDR=0.0.0.0:8080 \
    TRIGRASP_WEIGHTS=/opt/trigrasp/weights/gnac-mbv2.safetensors \
    TRIGRASP_BACKEND=gpu \
    TRIGRASP_PRECISION=auto \
    TRIGRASP_LOG_FORMAT=json \
    XDG_RUNTIME_DIR=/tmp \
    NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics
USER 10001:10001
EXPOSE 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
  CMD ["/usr/local/bin/trigrasp", "probe"]
ENTRYPOINT ["/usr/local/bin/trigrasp"]
CMD ["serve"]
# The OCI labels (deploy/build-image.sh passes the values, and the same facts as
# build-info.json, whose content also keys the layer cache: podman reuses a cached LABEL layer
# whatever the build arguments); last, so that new values do not invalidate the layers above.
COPY build-info.json /opt/trigrasp/build-info.json
ARG VERSION=unknown REVISION=unknown SOURCE=unknown CREATED=unknown MODEL_ID=unknown \
    WEIGHTS_SHA256=unknown
LABEL org.opencontainers.image.title="trigrasp" \
      org.opencontainers.image.description="Three-finger grasp detection (GNAC) over HTTP" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.source="${SOURCE}" \
      org.opencontainers.image.created="${CREATED}" \
      io.trigrasp.model-id="${MODEL_ID}" \
      io.trigrasp.weights-sha256="${WEIGHTS_SHA256}" \
      io.trigrasp.target="gpu"

# Mesa's lavapipe (mesa-vulkan-drivers: LLVM and what it pulls in, most of this image's size).
FROM vulkan AS lavapipe
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends mesa-vulkan-drivers \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/cache/apt/archives/*.deb

FROM lavapipe AS software
COPY trigrasp /usr/local/bin/trigrasp
COPY weights/ /opt/trigrasp/weights/
WORKDIR /opt/trigrasp
ENV TRIGRASP_ADDR=0.0.0.0:8080 \
    TRIGRASP_WEIGHTS=/opt/trigrasp/weights/gnac-mbv2.safetensors \
    TRIGRASP_BACKEND=software \
    TRIGRASP_PRECISION=auto \
    TRIGRASP_LOG_FORMAT=json \
    XDG_RUNTIME_DIR=/tmp
USER 10001:10001
EXPOSE 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
  CMD ["/usr/local/bin/trigrasp", "probe"]
ENTRYPOINT ["/usr/local/bin/trigrasp"]
CMD ["serve"]
# The OCI labels (deploy/build-image.sh passes the values, and the same facts as
# build-info.json, whose content also keys the layer cache: podman reuses a cached LABEL layer
# whatever the build arguments); last, so that new values do not invalidate the layers above.
COPY build-info.json /opt/trigrasp/build-info.json
ARG VERSION=unknown REVISION=unknown SOURCE=unknown CREATED=unknown MODEL_ID=unknown \
    WEIGHTS_SHA256=unknown
LABEL org.opencontainers.image.title="trigrasp" \
      org.opencontainers.image.description="Three-finger grasp detection (GNAC) over HTTP" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.source="${SOURCE}" \
      org.opencontainers.image.created="${CREATED}" \
      io.trigrasp.model-id="${MODEL_ID}" \
      io.trigrasp.weights-sha256="${WEIGHTS_SHA256}" \
      io.trigrasp.target="software"
