# kubectl apply -k deploy/k8s/gpu   (NVIDIA nodes: device plugin + container toolkit installed)
# Same namespace (trigrasp) as the base, the gpu image; every name gets -gpu and every selector
# trigrasp/variant=gpu, so the two variants can run side by side without selecting each
# other's pods.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../base
nameSuffix: -gpu
labels:
  - pairs: {trigrasp/variant: gpu}
    includeSelectors: true
images:
  # The gpu image (deploy/Dockerfile, target gpu: the Vulkan loader, no Mesa).
  - name: localhost/trigrasp
    newTag: "0.1.0-gpu"
patches:
  - path: deployment-gpu.yaml
  # CPU utilisation says little about a GPU pod: one replica, scaled by hand.
  - patch: |-
      $patch: delete
      apiVersion: autoscaling/v2
      kind: HorizontalPodAutoscaler
      metadata:
        name: trigrasp
