"""Tests of deploy/kustomize.py: python3 -m unittest deploy/test_kustomize.py (deploy/check.sh runs them).

Each case writes a small kustomization to a temporary folder and checks the rendering. With
KUSTOMIZE_REFERENCE=kubectl (deploy/check.sh sets it where kubectl is installed) every rendering
is also compared with `kubectl kustomize`'s of the same folder: the expectations below are
kustomize's own behaviour, not this renderer's idea of it.
"""

import os
import subprocess
import sys
import tempfile
import textwrap
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import kustomize  # noqa: E402

DEPLOYMENT = """
apiVersion: apps/v1
kind: Deployment
metadata: {name: app, labels: {app: a}}
spec:
  selector: {matchLabels: {app: a}}
  template:
    metadata: {labels: {app: a}}
    spec:
      topologySpreadConstraints:
        - {topologyKey: kubernetes.io/hostname, maxSkew: 1, whenUnsatisfiable: ScheduleAnyway,
           labelSelector: {matchLabels: {app: a}}}
      containers:
        - name: app
          image: example/app:1.0
          args: [serve]
          ports: [{name: http, containerPort: 8080}]
          env:
            - {name: A, value: "1"}
            - {name: B, value: "2"}
            - {name: C, value: "3"}
          resources: {limits: {cpu: "2", memory: 1Gi}}
        - name: sidecar
          image: example/sidecar
"""
SERVICE = """
apiVersion: v1
kind: Service
metadata: {name: app}
spec:
  selector: {app: a}
  ports: [{name: http, port: 80, targetPort: http}]
"""
HPA = """
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata: {name: app}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: app}
  minReplicas: 1
  maxReplicas: 2
"""
PDB = """
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata: {name: app}
spec: {maxUnavailable: 1}
"""
NAMESPACE = """
apiVersion: v1
kind: Namespace
metadata: {name: ns}
"""


class Tree:
    """A temporary folder of files: {relative path: text}."""

    def __init__(self, files):
        self.dir = tempfile.TemporaryDirectory()
        for path, text in files.items():
            full = os.path.join(self.dir.name, path)
            os.makedirs(os.path.dirname(full), exist_ok=True)
            with open(full, "w", encoding="utf-8") as f:
                f.write(textwrap.dedent(text))

    def build(self, sub=""):
        directory = os.path.join(self.dir.name, sub)
        out = kustomize.build(directory)
        if os.environ.get("KUSTOMIZE_REFERENCE") == "kubectl":
            reference = subprocess.run(["kubectl", "kustomize", directory], check=True,
                                       capture_output=True, text=True).stdout
            want = [d for d in kustomize.yaml.safe_load_all(reference) if d is not None]
            if out != want:
                raise AssertionError(f"differs from kubectl kustomize:\n{kustomize.dump(out)}\n"
                                     f"--- kubectl kustomize:\n{reference}")
        return out

    def close(self):
        self.dir.cleanup()


def by_kind(resources):
    return {r["kind"]: r for r in resources}


class KustomizeTest(unittest.TestCase):
    def render(self, files, sub=""):
        tree = Tree(files)
        self.addCleanup(tree.close)
        return tree.build(sub)

    def test_resources_order_and_namespace(self):
        out = self.render({
            "kustomization.yaml": "namespace: ns\nresources: [deployment.yaml, service.yaml, ns.yaml, pdb.yaml]\n",
            "deployment.yaml": DEPLOYMENT, "service.yaml": SERVICE, "ns.yaml": NAMESPACE, "pdb.yaml": PDB,
        })
        self.assertEqual([r["kind"] for r in out], ["Namespace", "Service", "Deployment", "PodDisruptionBudget"])
        self.assertNotIn("namespace", out[0]["metadata"])
        self.assertTrue(all(r["metadata"]["namespace"] == "ns" for r in out[1:]))

    def test_namespace_renames_the_namespace_object(self):
        out = self.render({"kustomization.yaml": "namespace: other\nresources: [ns.yaml]\n", "ns.yaml": NAMESPACE})
        self.assertEqual(out[0]["metadata"]["name"], "other")

    def test_strategic_merge_patch(self):
        out = self.render({
            "base/kustomization.yaml": "resources: [deployment.yaml]\n",
            "base/deployment.yaml": DEPLOYMENT,
            "overlay/kustomization.yaml": "resources: [../base]\npatches:\n  - path: patch.yaml\n",
            "overlay/patch.yaml": """
                apiVersion: apps/v1
                kind: Deployment
                metadata: {name: app}
                spec:
                  replicas: 3
                  template:
                    spec:
                      tolerations: [{key: gpu, operator: Exists}]
                      containers:
                        - name: app
                          args: [serve, --verbose]
                          ports: [{containerPort: 9090, name: admin}]
                          env:
                            - {name: C, value: "30"}
                            - {name: D, value: "4"}
                            - {name: A, value: null}
                          resources: {limits: {memory: 4Gi, nvidia.com/gpu: 1}}
            """,
        }, "overlay")
        (d,) = out
        self.assertEqual(d["spec"]["replicas"], 3)
        app, sidecar = d["spec"]["template"]["spec"]["containers"]
        self.assertEqual(sidecar, {"name": "sidecar", "image": "example/sidecar"})
        self.assertEqual(app["args"], ["serve", "--verbose"])  # lists without a merge key: replaced
        # A container's ports merge on containerPort.
        self.assertEqual(app["ports"], [{"name": "admin", "containerPort": 9090},
                                        {"name": "http", "containerPort": 8080}])
        # The patch's items first (merged), then the others; null removes a key.
        self.assertEqual(app["env"], [{"name": "C", "value": "30"}, {"name": "D", "value": "4"},
                                      {"name": "A"}, {"name": "B", "value": "2"}])
        self.assertEqual(app["resources"], {"limits": {"cpu": "2", "memory": "4Gi", "nvidia.com/gpu": 1}})
        self.assertEqual(d["spec"]["template"]["spec"]["tolerations"], [{"key": "gpu", "operator": "Exists"}])

    def test_inline_delete_patch_and_missing_target(self):
        files = {
            "kustomization.yaml": textwrap.dedent("""
                resources: [deployment.yaml, hpa.yaml]
                patches:
                  - patch: |-
                      $patch: delete
                      apiVersion: autoscaling/v2
                      kind: HorizontalPodAutoscaler
                      metadata: {name: app}
            """),
            "deployment.yaml": DEPLOYMENT, "hpa.yaml": HPA,
        }
        self.assertEqual([r["kind"] for r in self.render(files)], ["Deployment"])
        files["kustomization.yaml"] = files["kustomization.yaml"].replace("name: app}", "name: other}")
        with self.assertRaisesRegex(kustomize.KustomizeError, "no resource HorizontalPodAutoscaler/other"):
            self.render(files)

    def test_labels_with_selectors_override_and_reach_every_selector(self):
        out = by_kind(self.render({
            "kustomization.yaml": textwrap.dedent("""
                resources: [deployment.yaml, service.yaml, pdb.yaml]
                labels:
                  - pairs: {app: b, tier: x}
                    includeSelectors: true
            """),
            "deployment.yaml": DEPLOYMENT, "service.yaml": SERVICE, "pdb.yaml": PDB,
        }))
        want = {"app": "b", "tier": "x"}
        d = out["Deployment"]
        self.assertEqual(d["metadata"]["labels"], want)
        self.assertEqual(d["spec"]["selector"]["matchLabels"], want)
        self.assertEqual(d["spec"]["template"]["metadata"]["labels"], want)
        tsc = d["spec"]["template"]["spec"]["topologySpreadConstraints"][0]
        self.assertEqual(tsc["labelSelector"]["matchLabels"], want)
        self.assertEqual(out["Service"]["spec"]["selector"], want)
        # A PDB without a selector does not get one (kustomize: create false).
        self.assertNotIn("selector", out["PodDisruptionBudget"]["spec"])
        self.assertEqual(out["PodDisruptionBudget"]["metadata"]["labels"], want)

    def test_labels_without_selectors_and_common_labels(self):
        files = {"kustomization.yaml": "resources: [deployment.yaml]\nlabels:\n  - pairs: {team: t}\n",
                 "deployment.yaml": DEPLOYMENT}
        (d,) = self.render(files)
        self.assertEqual(d["metadata"]["labels"], {"app": "a", "team": "t"})
        self.assertEqual(d["spec"]["selector"]["matchLabels"], {"app": "a"})
        self.assertEqual(d["spec"]["template"]["metadata"]["labels"], {"app": "a"})
        files["kustomization.yaml"] = "resources: [deployment.yaml]\ncommonLabels: {team: t}\n"
        (d,) = self.render(files)
        self.assertEqual(d["spec"]["selector"]["matchLabels"], {"app": "a", "team": "t"})

    def test_name_suffix_follows_references_and_spares_namespaces(self):
        out = by_kind(self.render({
            "kustomization.yaml": "namePrefix: p-\nnameSuffix: -gpu\nresources: [ns.yaml, deployment.yaml, hpa.yaml]\n",
            "ns.yaml": NAMESPACE, "deployment.yaml": DEPLOYMENT, "hpa.yaml": HPA,
        }))
        self.assertEqual(out["Namespace"]["metadata"]["name"], "ns")
        self.assertEqual(out["Deployment"]["metadata"]["name"], "p-app-gpu")
        self.assertEqual(out["HorizontalPodAutoscaler"]["metadata"]["name"], "p-app-gpu")
        self.assertEqual(out["HorizontalPodAutoscaler"]["spec"]["scaleTargetRef"]["name"], "p-app-gpu")

    def test_renaming_an_unreferenced_kind_is_refused(self):
        with self.assertRaisesRegex(kustomize.KustomizeError, "ConfigMap"):
            self.render({"kustomization.yaml": "nameSuffix: -x\nresources: [cm.yaml]\n",
                         "cm.yaml": "apiVersion: v1\nkind: ConfigMap\nmetadata: {name: c}\n"})

    def test_images(self):
        files = {"kustomization.yaml": textwrap.dedent("""
                     resources: [deployment.yaml]
                     images:
                       - {name: example/app, newTag: "2.0"}
                       - {name: example/sidecar, newName: registry.example:5000/sidecar, digest: "sha256:abc"}
                 """), "deployment.yaml": DEPLOYMENT}
        (d,) = self.render(files)
        app, sidecar = d["spec"]["template"]["spec"]["containers"]
        self.assertEqual(app["image"], "example/app:2.0")
        self.assertEqual(sidecar["image"], "registry.example:5000/sidecar@sha256:abc")
        self.assertEqual(kustomize._split_image("registry.example:5000/a/b:1.2@sha256:f"),
                         ("registry.example:5000/a/b", "1.2", "sha256:f"))

    def test_unsupported_fields_are_refused(self):
        for field in ("configMapGenerator: []\n", "replicas: []\n", "patchesJson6902: []\n"):
            with self.assertRaisesRegex(kustomize.KustomizeError, "unsupported fields"):
                self.render({"kustomization.yaml": "resources: [d.yaml]\n" + field, "d.yaml": DEPLOYMENT})
        with self.assertRaisesRegex(kustomize.KustomizeError, "without target"):
            self.render({"kustomization.yaml": "resources: [d.yaml]\npatches:\n  - path: p.yaml\n    target: {kind: Deployment}\n",
                         "d.yaml": DEPLOYMENT, "p.yaml": DEPLOYMENT})

    def test_the_repository_kustomizations_render(self):
        root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "k8s")
        base = by_kind(kustomize.build(os.path.join(root, "base")))
        gpu = by_kind(kustomize.build(os.path.join(root, "gpu")))
        self.assertIn("HorizontalPodAutoscaler", base)
        self.assertNotIn("HorizontalPodAutoscaler", gpu)
        self.assertEqual(gpu["Deployment"]["metadata"]["name"], "trigrasp-gpu")
        self.assertEqual(gpu["Deployment"]["spec"]["template"]["spec"]["runtimeClassName"], "nvidia")


if __name__ == "__main__":
    unittest.main()
