#!/usr/bin/env python3
"""A small kustomize renderer: `python3 deploy/kustomize.py DIR` prints what `kubectl kustomize DIR`
prints, for the kustomize features this repository's manifests use, and refuses the rest.

deploy/check.sh renders with `kubectl kustomize` where kubectl is installed and with this file
everywhere, and fails when the two disagree; where there is no kubectl this file's rendering
is the one that is validated. Tests: deploy/test_kustomize.py.

Supported kustomization fields: resources (files and directories), patches (strategic-merge
patches by `path:` or inline `patch:`, matched by kind and name, `$patch: delete` included;
no `target:`), namespace, namePrefix, nameSuffix, labels (pairs, includeSelectors,
includeTemplates), commonLabels, images (name, newName, newTag, digest).
Anything else is an error, never ignored. Needs PyYAML.
"""

from __future__ import annotations

import copy
import os
import sys
from typing import Any

import yaml

KUSTOMIZATION_FILES = ("kustomization.yaml", "kustomization.yml", "Kustomization")
SUPPORTED_FIELDS = {
    "apiVersion", "kind", "resources", "patches", "namespace", "namePrefix", "nameSuffix",
    "labels", "commonLabels", "images",
}

# Kinds that live outside namespaces (the namespace field leaves them alone).
CLUSTER_SCOPED = {
    "Namespace", "ClusterRole", "ClusterRoleBinding", "CustomResourceDefinition",
    "PersistentVolume", "StorageClass", "PriorityClass", "RuntimeClass", "IngressClass",
    "MutatingWebhookConfiguration", "ValidatingWebhookConfiguration", "APIService",
}
# Kinds whose name prefix/suffix would need references rewritten that this renderer does not
# rewrite (only a HorizontalPodAutoscaler's scaleTargetRef is): refused rather than left stale.
UNREFERENCED_RENAMES = {"ConfigMap", "Secret", "ServiceAccount", "PersistentVolumeClaim", "Role"}
WORKLOADS = {"Deployment", "StatefulSet", "ReplicaSet", "DaemonSet"}

# kustomize's legacy output order: these kinds first, in this order; webhooks last.
ORDER_FIRST = [
    "Namespace", "ResourceQuota", "StorageClass", "CustomResourceDefinition", "ServiceAccount",
    "PodSecurityPolicy", "Role", "ClusterRole", "RoleBinding", "ClusterRoleBinding", "ConfigMap",
    "Secret", "Endpoints", "Service", "LimitRange", "PriorityClass", "PersistentVolume",
    "PersistentVolumeClaim", "Deployment", "StatefulSet", "CronJob", "PodDisruptionBudget",
]
ORDER_LAST = ["MutatingWebhookConfiguration", "ValidatingWebhookConfiguration"]

# Strategic merge: the merge key of the lists that have one (others are replaced whole).
MERGE_KEYS = {
    "containers": "name", "initContainers": "name", "ephemeralContainers": "name",
    "env": "name", "volumes": "name", "volumeMounts": "mountPath", "imagePullSecrets": "name",
    "topologySpreadConstraints": "topologyKey", "hostAliases": "ip",
}


class KustomizeError(Exception):
    pass


# ---------------------------------------------------------------------------------------------
# Label field specs: (path, kinds or None for every kind, create). Paths step through lists.
# kustomize's commonLabels field specs, reduced to the kinds a deployment of this kind has.

def _template_label_specs() -> list[tuple[str, set[str] | None, bool]]:
    return [("spec/template/metadata/labels", WORKLOADS | {"Job"}, True),
            ("spec/jobTemplate/spec/template/metadata/labels", {"CronJob"}, True),
            ("spec/jobTemplate/metadata/labels", {"CronJob"}, True)]


def _selector_specs() -> list[tuple[str, set[str] | None, bool]]:
    affinity = "spec/template/spec/affinity"
    pod_affinity = [
        f"{affinity}/{a}/preferredDuringSchedulingIgnoredDuringExecution/podAffinityTerm/labelSelector/matchLabels"
        for a in ("podAffinity", "podAntiAffinity")
    ] + [
        f"{affinity}/{a}/requiredDuringSchedulingIgnoredDuringExecution/labelSelector/matchLabels"
        for a in ("podAffinity", "podAntiAffinity")
    ]
    specs = [
        ("spec/selector", {"Service"}, True),
        ("spec/selector/matchLabels", WORKLOADS, True),
        ("spec/selector/matchLabels", {"Job", "PodDisruptionBudget"}, False),
        ("spec/jobTemplate/spec/selector/matchLabels", {"CronJob"}, False),
        ("spec/podSelector/matchLabels", {"NetworkPolicy"}, False),
        ("spec/ingress/from/podSelector/matchLabels", {"NetworkPolicy"}, False),
        ("spec/egress/to/podSelector/matchLabels", {"NetworkPolicy"}, False),
        ("spec/template/spec/topologySpreadConstraints/labelSelector/matchLabels",
         {"Deployment", "StatefulSet"}, False),
    ]
    specs += [(p, {"Deployment", "StatefulSet"}, False) for p in pod_affinity]
    return specs


def _set_in(node: Any, steps: list[str], values: dict[str, str], create: bool) -> None:
    """Merges values into the map at steps under node (every element where a step is a list)."""
    if isinstance(node, list):
        for item in node:
            _set_in(item, steps, values, create)
        return
    if not isinstance(node, dict):
        return
    key, rest = steps[0], steps[1:]
    if key not in node or node[key] is None:
        if not create:
            return
        node[key] = {}
    if rest:
        _set_in(node[key], rest, values, create)
    elif isinstance(node[key], dict):
        node[key].update(values)
    else:
        raise KustomizeError(f"{key} is not a map")


def apply_labels(resources: list[dict], pairs: dict[str, str], selectors: bool, templates: bool) -> None:
    pairs = {str(k): str(v) for k, v in pairs.items()}
    specs: list[tuple[str, set[str] | None, bool]] = [("metadata/labels", None, True)]
    if selectors or templates:
        specs += _template_label_specs()
    if selectors:
        specs += _selector_specs()
    for r in resources:
        for path, kinds, create in specs:
            if kinds is None or r.get("kind") in kinds:
                _set_in(r, path.split("/"), pairs, create)


# ---------------------------------------------------------------------------------------------
# Strategic merge patches

def merge(dest: Any, patch: Any, parent: str = "") -> Any:
    """dest with the strategic-merge patch applied (neither is changed); parent: dest's key."""
    if not isinstance(dest, dict) or not isinstance(patch, dict):
        return copy.deepcopy(patch)
    out = copy.deepcopy(dest)
    for key, value in patch.items():
        if key.startswith("$"):
            raise KustomizeError(f"directive {key} is not supported")
        if value is None:
            out.pop(key, None)
        elif isinstance(value, list) and isinstance(out.get(key), list):
            merge_key = MERGE_KEYS.get(key)
            if key == "ports":  # a container's ports, or a Service's
                merge_key = "containerPort" if parent in ("containers", "initContainers") else "port"
            out[key] = _merge_list(out[key], value, merge_key, key)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value, key)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _merge_list(dest: list, patch: list, key: str | None, name: str) -> list:
    if key is None or not all(isinstance(p, dict) and key in p for p in patch):
        return copy.deepcopy(patch)  # no merge key: the patch's list replaces dest's
    out, used = [], set()
    for p in patch:
        if "$patch" in p:
            raise KustomizeError(f"list directive $patch in {name} is not supported")
        match = next((i for i, d in enumerate(dest)
                      if i not in used and isinstance(d, dict) and d.get(key) == p[key]), None)
        if match is None:
            out.append(copy.deepcopy(p))
        else:
            used.add(match)
            out.append(merge(dest[match], p, name))
    # As kustomize (kyaml) writes them: the patch's items first, then dest's others in order.
    return out + [copy.deepcopy(d) for i, d in enumerate(dest) if i not in used]


def _matches(resource: dict, patch: dict) -> bool:
    meta_r, meta_p = resource.get("metadata", {}), patch.get("metadata", {})
    if resource.get("kind") != patch.get("kind") or meta_r.get("name") != meta_p.get("name"):
        return False
    if "namespace" in meta_p and meta_r.get("namespace") != meta_p["namespace"]:
        return False
    group = lambda doc: str(doc.get("apiVersion", "")).rpartition("/")[0]  # noqa: E731
    return "apiVersion" not in patch or group(resource) == group(patch)


def apply_patch(resources: list[dict], patch: dict, origin: str) -> list[dict]:
    if not isinstance(patch, dict) or "kind" not in patch or "name" not in patch.get("metadata", {}):
        raise KustomizeError(f"{origin}: a patch needs kind and metadata.name")
    hits = [i for i, r in enumerate(resources) if _matches(r, patch)]
    if not hits:
        raise KustomizeError(f"{origin}: no resource {patch['kind']}/{patch['metadata']['name']} to patch")
    if len(hits) > 1:
        raise KustomizeError(f"{origin}: {patch['kind']}/{patch['metadata']['name']} matches several resources")
    (i,) = hits
    directive = patch.get("$patch")
    if directive == "delete":
        return resources[:i] + resources[i + 1:]
    if directive is not None:
        raise KustomizeError(f"{origin}: $patch: {directive} is not supported")
    merged = merge(resources[i], {k: v for k, v in patch.items() if k != "$patch"})
    return resources[:i] + [merged] + resources[i + 1:]


# ---------------------------------------------------------------------------------------------
# Images, names, namespace

def _split_image(image: str) -> tuple[str, str, str]:
    """(name, tag, digest) of an image reference."""
    name, _, digest = image.partition("@")
    slash = name.rfind("/")
    colon = name.rfind(":")
    tag = ""
    if colon > slash:
        name, tag = name[:colon], name[colon + 1:]
    return name, tag, digest


def _containers(node: Any):
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("containers", "initContainers", "ephemeralContainers") and isinstance(value, list):
                yield from (c for c in value if isinstance(c, dict))
            else:
                yield from _containers(value)
    elif isinstance(node, list):
        for item in node:
            yield from _containers(item)


def apply_images(resources: list[dict], images: list[dict]) -> None:
    for entry in images:
        unknown = set(entry) - {"name", "newName", "newTag", "digest"}
        if unknown or "name" not in entry:
            raise KustomizeError(f"images: unsupported entry {entry!r}")
        for r in resources:
            for c in _containers(r):
                if "image" not in c:
                    continue
                name, tag, digest = _split_image(str(c["image"]))
                if name != entry["name"]:
                    continue
                name = entry.get("newName", name)
                if "newTag" in entry:
                    tag, digest = str(entry["newTag"]), ""
                if "digest" in entry:
                    tag, digest = "", str(entry["digest"])
                c["image"] = name + (f":{tag}" if tag else "") + (f"@{digest}" if digest else "")


def apply_names(resources: list[dict], prefix: str, suffix: str) -> dict[tuple[str, str], str]:
    """Renames; returns (kind, old name) -> new name."""
    renamed: dict[tuple[str, str], str] = {}
    for r in resources:
        kind = r.get("kind")
        if kind in ("Namespace", "CustomResourceDefinition"):
            continue
        if kind in UNREFERENCED_RENAMES:
            raise KustomizeError(f"renaming a {kind} would leave references to it stale: not supported")
        old = r["metadata"]["name"]
        r["metadata"]["name"] = f"{prefix}{old}{suffix}"
        renamed[(kind, old)] = r["metadata"]["name"]
    for r in resources:
        if r.get("kind") == "HorizontalPodAutoscaler":
            ref = r.get("spec", {}).get("scaleTargetRef", {})
            new = renamed.get((ref.get("kind"), ref.get("name")))
            if new:
                ref["name"] = new
    return renamed


def apply_namespace(resources: list[dict], namespace: str) -> None:
    for r in resources:
        if r.get("kind") == "Namespace":
            r["metadata"]["name"] = namespace
        elif r.get("kind") not in CLUSTER_SCOPED:
            r["metadata"]["namespace"] = namespace


# ---------------------------------------------------------------------------------------------

def _load_yaml_docs(path: str) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        docs = [d for d in yaml.safe_load_all(f) if d is not None]
    for d in docs:
        if not isinstance(d, dict) or "kind" not in d or "name" not in d.get("metadata", {}):
            raise KustomizeError(f"{path}: a resource needs kind and metadata.name")
    return docs


def _kustomization_file(directory: str) -> str:
    for name in KUSTOMIZATION_FILES:
        path = os.path.join(directory, name)
        if os.path.isfile(path):
            return path
    raise KustomizeError(f"{directory}: no kustomization.yaml")


def build(directory: str) -> list[dict]:
    """The resources of the kustomization in directory, transformed, in kustomize's order."""
    return sort_resources(_build(os.path.abspath(directory), ()))


def _build(directory: str, stack: tuple[str, ...]) -> list[dict]:
    if directory in stack:
        raise KustomizeError(f"{directory}: kustomizations include each other")
    path = _kustomization_file(directory)
    with open(path, encoding="utf-8") as f:
        k = yaml.safe_load(f) or {}
    unknown = set(k) - SUPPORTED_FIELDS
    if unknown:
        raise KustomizeError(f"{path}: unsupported fields {sorted(unknown)}: use kubectl kustomize")
    resources: list[dict] = []
    for entry in k.get("resources") or []:
        target = os.path.normpath(os.path.join(directory, entry))
        if os.path.isdir(target):
            resources += _build(target, stack + (directory,))
        elif os.path.isfile(target):
            if not target.startswith(directory + os.sep):
                raise KustomizeError(f"{path}: file {entry} is outside the kustomization's folder")
            resources += _load_yaml_docs(target)
        else:
            raise KustomizeError(f"{path}: resource {entry} not found")
    # kustomize's order: patches, namespace, prefix/suffix, labels, images.
    for n, entry in enumerate(k.get("patches") or []):
        origin = f"{path}: patches[{n}]"
        if set(entry) - {"path", "patch"} or len(entry) != 1:
            raise KustomizeError(f"{origin}: only a path or an inline patch, without target, is supported")
        if "path" in entry:
            with open(os.path.join(directory, entry["path"]), encoding="utf-8") as f:
                patches = [d for d in yaml.safe_load_all(f) if d is not None]
        else:
            patches = [d for d in yaml.safe_load_all(entry["patch"]) if d is not None]
        for patch in patches:
            resources = apply_patch(resources, patch, origin)
    if k.get("namespace"):
        apply_namespace(resources, str(k["namespace"]))
    if k.get("namePrefix") or k.get("nameSuffix"):
        apply_names(resources, str(k.get("namePrefix", "")), str(k.get("nameSuffix", "")))
    if k.get("commonLabels"):
        apply_labels(resources, k["commonLabels"], selectors=True, templates=True)
    for entry in k.get("labels") or []:
        if set(entry) - {"pairs", "includeSelectors", "includeTemplates"}:
            raise KustomizeError(f"{path}: labels: unsupported entry {entry!r}")
        apply_labels(resources, entry.get("pairs") or {}, bool(entry.get("includeSelectors")),
                     bool(entry.get("includeTemplates")))
    if k.get("images"):
        apply_images(resources, k["images"])
    return resources


def _order(r: dict) -> tuple:
    kind = r.get("kind", "")
    if kind in ORDER_FIRST:
        rank = ORDER_FIRST.index(kind)
    elif kind in ORDER_LAST:
        rank = len(ORDER_FIRST) + 1 + ORDER_LAST.index(kind)
    else:
        rank = len(ORDER_FIRST)
    meta = r.get("metadata", {})
    return (rank, kind, meta.get("namespace", ""), meta.get("name", ""))


def sort_resources(resources: list[dict]) -> list[dict]:
    return sorted(resources, key=_order)


def dump(resources: list[dict]) -> str:
    return yaml.safe_dump_all(resources, sort_keys=True, default_flow_style=False, width=1000)


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[1].startswith("-"):
        print(f"usage: {argv[0]} KUSTOMIZATION_DIR   (prints the rendered YAML)", file=sys.stderr)
        return 2
    try:
        sys.stdout.write(dump(build(argv[1])))
    except (KustomizeError, OSError, yaml.YAMLError) as e:
        print(f"kustomize.py: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
