# kubectl apply -k deploy/k8s/gpu   (NVIDIA nodes: device plugin + container toolkit installed)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../base
nameSuffix: -gpu
labels:
  - pairs: {trigrasp/variant: gpu}
patches:
  - path: deployment-gpu.yaml
