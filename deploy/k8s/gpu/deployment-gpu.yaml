# GPU variant: one NVIDIA GPU per pod through the device plugin; the container toolkit mounts
# the driver's Vulkan ICD when NVIDIA_DRIVER_CAPABILITIES includes "graphics", and the service
# insists on a hardware adapter (TRIGRASP_BACKEND=gpu: it fails to start rather than fall back).
#
# Node selection: the nvidia.com/gpu limit alone keeps the pod off nodes without a GPU (only
# nodes whose device plugin advertises the resource fit); the toleration lets it onto GPU nodes
# tainted nvidia.com/gpu:NoSchedule; runtimeClassName nvidia needs that RuntimeClass (the GPU
# Operator's, which may add its own node selector). To pin a GPU model, add e.g.
#   nodeSelector: {nvidia.com/gpu.product: NVIDIA-H100-80GB-HBM3}   (GPU feature discovery label)
apiVersion: apps/v1
kind: Deployment
metadata:
  name: trigrasp
spec:
  # One GPU pod; no HorizontalPodAutoscaler in this overlay (kustomization.yaml).
  replicas: 1
  template:
    spec:
      runtimeClassName: nvidia
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: trigrasp
          env:
            - {name: TRIGRASP_BACKEND, value: gpu}
            - {name: TRIGRASP_WORKERS, value: "2"}
            - {name: NVIDIA_VISIBLE_DEVICES, value: all}
            - {name: NVIDIA_DRIVER_CAPABILITIES, value: "compute,utility,graphics"}
          # Merged with the base's: the CPU request and limit (1 and 2) stay, memory grows for
          # the driver's and the second worker's share.
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 4Gi, nvidia.com/gpu: 1}
