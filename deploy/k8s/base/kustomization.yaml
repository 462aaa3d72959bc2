# kubectl apply -k deploy/k8s/base   (CPU nodes; namespace trigrasp)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: trigrasp
resources:
  - namespace.yaml
  - deployment.yaml
  - service.yaml
  - networkpolicy.yaml
  - pdb.yaml
  - hpa.yaml
images:
  # The cpu image (deploy/Dockerfile, target cpu): the crate's version (Cargo.toml) and the
  # target; deploy/check.sh fails when they differ. Pushed to a registry: kustomize edit set
  # image localhost/trigrasp=REGISTRY/trigrasp:0.1.0-cpu@sha256:...
  - name: localhost/trigrasp
    newTag: "0.1.0-cpu"
