# docker compose -f deploy/compose.yaml up                                   (CPU, image cpu)
# docker compose -f deploy/compose.yaml --profile gpu up trigrasp-gpu        (NVIDIA container toolkit)
# docker compose -f deploy/compose.yaml --profile software up trigrasp-software   (Mesa lavapipe)
# The images are built by deploy/build-image.sh, tagged VERSION-TARGET with the crate's version
# (Cargo.toml) and the Dockerfile target named by each service's trigrasp/variant label
# (deploy/check.sh fails when a tag differs).
x-trigrasp: &trigrasp
  command: ["serve"]
  stop_signal: SIGTERM
  stop_grace_period: 45s
  read_only: true
  tmpfs: [/tmp]
  cap_drop: [ALL]
  security_opt: [no-new-privileges:true]
  healthcheck:
    # The images' own HEALTHCHECK: the binary asks /health/ready (the cpu image has no shell).
    test: ["CMD", "/usr/local/bin/trigrasp", "probe"]
    interval: 10s
    timeout: 3s
    retries: 3
    start_period: 120s

services:
  trigrasp:
    <<: *trigrasp
    image: localhost/trigrasp:0.1.0-cpu
    labels: {trigrasp/variant: cpu}
    ports: ["8080:8080"]
    environment:
      TRIGRASP_BACKEND: cpu
      # bf16 on AMX CPUs (about 3x faster; accuracy within one crop per split, docs/accuracy.md), f32 elsewhere.
      TRIGRASP_PRECISION: auto
      TRIGRASP_DRAIN_DELAY_MS: "2000"
  trigrasp-gpu:
    <<: *trigrasp
    image: localhost/trigrasp:0.1.0-gpu
    labels: {trigrasp/variant: gpu}
    profiles: [gpu]
    ports: ["8081:8080"]
    environment:
      TRIGRASP_BACKEND: gpu
      # "graphics" makes the container toolkit mount the driver's Vulkan ICD.
      NVIDIA_DRIVER_CAPABILITIES: compute,utility,graphics
    deploy:
      resources:
        reservations:
          devices:
            - {driver: nvidia, count: 1, capabilities: [gpu, graphics, compute, utility]}
  trigrasp-software:
    <<: *trigrasp
    image: localhost/trigrasp:0.1.0-software
    labels: {trigrasp/variant: software}
    profiles: [software]
    ports: ["8082:8080"]
    environment:
      TRIGRASP_BACKEND: software
