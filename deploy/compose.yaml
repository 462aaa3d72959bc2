# docker compose -f deploy/compose.yaml up            (CPU)
# docker compose -f deploy/compose.yaml --profile gpu up trigrasp-gpu   (NVIDIA container toolkit)
# The image is built by deploy/build-image.sh, tagged with the crate's version (Cargo.toml;
# deploy/check.sh fails when this tag differs).
x-trigrasp: &trigrasp
  image: localhost/trigrasp:0.1.0
  command: ["serve"]
  stop_signal: SIGTERM
  stop_grace_period: 45s
  read_only: true
  tmpfs: [/tmp]
  healthcheck:
    # No curl in the image: bash's /dev/tcp asks /health/ready.
    test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /health/ready HTTP/1.0\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]
    interval: 10s
    timeout: 3s
    retries: 3
    start_period: 120s

services:
  trigrasp:
    <<: *trigrasp
    ports: ["8080:8080"]
    environment:
      TRIGRASP_BACKEND: cpu
      # bf16 on AMX CPUs (about 3x faster; accuracy within one crop per split, docs/accuracy.md), f32 elsewhere.
      TRIGRASP_PRECISION: auto
      TRIGRASP_DRAIN_DELAY_MS: "2000"
  trigrasp-gpu:
    <<: *trigrasp
    profiles: [gpu]
    ports: ["8081:8080"]
    environment:
      TRIGRASP_BACKEND: gpu
      NVIDIA_DRIVER_CAPABILITIES: compute,utility,graphics
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, count: 1, capabilities: [gpu, graphics, compute, utility]}
