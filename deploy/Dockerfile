# Runtime image of the trigrasp grasp service.
#
# The binary is built on the host (`cargo build --release`) and copied in with the shipped
# weights: deploy/build-image.sh assembles the build context (trigrasp, weights/) and builds
# this file with `podman build --isolation=chroot` on a base made locally with debootstrap
# (BASE=localhost/trigrasp-base:bookworm). With a registry at hand, the default base works too.
#
# Backends: without a GPU the service runs the native CPU path (TRIGRASP_BACKEND=auto or cpu),
# or the WGSL kernels on Mesa's software Vulkan adapter (lavapipe, from mesa-vulkan-drivers:
# TRIGRASP_BACKEND=software). NVIDIA route: run with the NVIDIA container toolkit and
# NVIDIA_DRIVER_CAPABILITIES including "graphics" (set below): the toolkit mounts the driver's
# Vulkan ICD (nvidia_icd.json) and libraries into the container, the Vulkan loader here finds
# them, and TRIGRASP_BACKEND=gpu (or auto) picks the GPU. See deploy/k8s/gpu and compose.yaml.
ARG BASE=docker.io/library/debian:bookworm-slim
FROM ${BASE}

# Versions come from the base's suite (bookworm); pinning them would break on every point release.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libvulkan1 mesa-vulkan-drivers \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 trigrasp \
    && useradd --system --uid 10001 --gid 10001 --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin trigrasp

COPY trigrasp /usr/local/bin/trigrasp
COPY weights/ /opt/trigrasp/weights/

WORKDIR /opt/trigrasp
ENV TRIGRASP_ADDR=0.0.0.0:8080 \
    TRIGRASP_WEIGHTS=/opt/trigrasp/weights/gnac-mbv2.safetensors \
    TRIGRASP_BACKEND=auto \
    TRIGRASP_PRECISION=auto \
    TRIGRASP_LOG_FORMAT=json \
    XDG_RUNTIME_DIR=/tmp \
    NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics

USER 10001:10001
EXPOSE 8080
STOPSIGNAL SIGTERM
# For docker and compose (Kubernetes uses its own probes; podman keeps this only with
# `--format docker`). No curl in the image: bash's /dev/tcp asks /health/ready.
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
  CMD ["bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /health/ready HTTP/1.0\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]
ENTRYPOINT ["/usr/local/bin/trigrasp"]
CMD ["serve"]
