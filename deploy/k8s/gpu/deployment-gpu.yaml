# GPU variant: one NVIDIA GPU per pod through the device plugin; the container toolkit mounts
# the driver's Vulkan ICD when NVIDIA_DRIVER_CAPABILITIES includes "graphics", and the service
# insists on a hardware adapter (TRIGRASP_BACKEND=gpu: it fails to start rather than fall back).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: trigrasp
spec:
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
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {memory: 4Gi, nvidia.com/gpu: 1}
