#!/usr/bin/env python3
"""Helpers of deploy/check.sh (run with the venv's python, which has PyYAML):

  check_tools.py manifests BASE.yaml GPU.yaml
                                            the rules of deploy/README.md that no linter checks
                                            (manifests, compose.yaml, deploy/Dockerfile's targets)
  check_tools.py checkov REPORT.json...     checkov's findings: counts, failures, stale skips

Each exits non-zero, with a message, when its check fails.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tomllib

import yaml

DEPLOY = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(DEPLOY)
SKIPS = os.path.join(DEPLOY, "checkov-skips.txt")
README = os.path.join(DEPLOY, "README.md")
README_BEGIN, README_END = "<!-- checkov-skips.txt: begin -->", "<!-- checkov-skips.txt: end -->"
NAMESPACE = "trigrasp"
API_PORT = 8080
UID = 10001
VARIANT = "trigrasp/variant"


def fail(message: str) -> None:
    print(f"FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def read_skips() -> list[tuple[str, str]]:
    skips = []
    with open(SKIPS, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            check_id, _, reason = line.partition(" ")
            if not re.fullmatch(r"CKV2?_[A-Z0-9]+_\d+", check_id) or not reason.strip():
                fail(f"{SKIPS}:{n}: want 'CKV_..._N reason', got {line!r}")
            skips.append((check_id, reason.strip()))
    return skips


def readme_table(skips: list[tuple[str, str]]) -> str:
    rows = ["| check | why it is skipped |", "|---|---|"]
    rows += ["| `%s` | %s |" % (i, reason.replace("|", "\\|")) for i, reason in skips]
    return "\n".join(rows)


def load(path: str) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        return [d for d in yaml.safe_load_all(f) if d is not None]


def cargo_version() -> str:
    with open(os.path.join(ROOT, "Cargo.toml"), "rb") as f:
        return tomllib.load(f)["package"]["version"]


def selectors(r: dict) -> list[dict]:
    """Every label selector of a resource, as a map."""
    spec, kind = r.get("spec", {}), r["kind"]
    if kind == "Service":
        return [spec.get("selector") or {}]
    if kind in ("Deployment", "PodDisruptionBudget"):
        return [(spec.get("selector") or {}).get("matchLabels") or {}]
    if kind == "NetworkPolicy":
        return [(spec.get("podSelector") or {}).get("matchLabels") or {}]
    return []


def check_render(path: str, variant: str, version: str) -> list[str]:
    problems = []
    resources = load(path)
    kinds = {r["kind"] for r in resources}
    for want in ("Namespace", "Deployment", "Service", "NetworkPolicy", "PodDisruptionBudget"):
        if want not in kinds:
            problems.append(f"no {want}")
    for r in resources:
        name = f"{r['kind']}/{r['metadata']['name']}"
        if r["kind"] == "Namespace":
            if r["metadata"]["name"] != NAMESPACE:
                problems.append(f"{name}: the namespace is {NAMESPACE}")
        elif r["metadata"].get("namespace") != NAMESPACE:
            problems.append(f"{name}: not in namespace {NAMESPACE}")
        for s in selectors(r):
            # The CPU and GPU variants run side by side: no selector may match the other's pods.
            if s.get(VARIANT) != variant:
                problems.append(f"{name}: selector {s} lacks {VARIANT}={variant}")
        if r["kind"] == "Deployment":
            pod = r["spec"]["template"]
            if pod["metadata"]["labels"].get(VARIANT) != variant:
                problems.append(f"{name}: pods lack {VARIANT}={variant}")
            notes = pod["metadata"].get("annotations", {})
            if (notes.get("prometheus.io/scrape"), notes.get("prometheus.io/port"), notes.get("prometheus.io/path")) \
                    != ("true", str(API_PORT), "/metrics"):
                problems.append(f"{name}: no Prometheus scrape annotations for /metrics on {API_PORT}")
            spec = pod["spec"]
            if spec.get("automountServiceAccountToken") is not False:
                problems.append(f"{name}: automountServiceAccountToken is not false")
            ctx = spec.get("securityContext", {})
            if (ctx.get("runAsNonRoot"), ctx.get("runAsUser"), (ctx.get("seccompProfile") or {}).get("type")) \
                    != (True, UID, "RuntimeDefault"):
                problems.append(f"{name}: pod securityContext is not runAsNonRoot, uid {UID}, seccomp RuntimeDefault")
            for c in spec["containers"]:
                # The image of the variant's target (deploy/Dockerfile), tagged VERSION-TARGET.
                image, tag = c["image"], f"{version}-{variant}"
                if not image.endswith(f":{tag}") and f":{tag}@" not in image:
                    problems.append(f"{name}: image {image} is not the crate's version and target {tag}")
                cs = c.get("securityContext", {})
                if cs.get("readOnlyRootFilesystem") is not True or cs.get("allowPrivilegeEscalation") is not False \
                        or (cs.get("capabilities") or {}).get("drop") != ["ALL"]:
                    problems.append(f"{name}/{c['name']}: not read-only root, no escalation, ALL capabilities dropped")
                res = c.get("resources", {})
                for part in ("requests", "limits"):
                    for what in ("cpu", "memory"):
                        if what not in res.get(part, {}):
                            problems.append(f"{name}/{c['name']}: no {what} {part}")
        if r["kind"] == "NetworkPolicy":
            ports = [(p.get("protocol", "TCP"), p.get("port")) for rule in r["spec"].get("ingress", [])
                     for p in rule.get("ports", [])]
            if ports != [("TCP", API_PORT)] or len(r["spec"].get("ingress", [])) != 1:
                problems.append(f"{name}: ingress is not the API port {API_PORT} alone: {ports}")
    return [f"{path}: {p}" for p in problems]


TARGETS = ("cpu", "gpu", "software")


def dockerfile_stages(path: str) -> dict[str, dict]:
    """Each stage of a Dockerfile: its FROM image and its last USER (continuation lines joined)."""
    with open(path, encoding="utf-8") as f:
        text = re.sub(r"\\\n", " ", f.read())
    stages, current = {}, None
    for line in text.splitlines():
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        op = words[0].upper()
        if op == "FROM":
            name = words[3] if len(words) >= 4 and words[2].upper() == "AS" else f"#{len(stages)}"
            current = stages.setdefault(name, {"from": words[1], "user": None, "healthcheck": False})
        elif current is not None and op == "USER":
            current["user"] = words[1]
        elif current is not None and op == "HEALTHCHECK":
            current["healthcheck"] = True
    return stages


def check_dockerfile(path: str) -> list[str]:
    """deploy/Dockerfile has the targets build-image.sh, compose.yaml and k8s/ name: cpu FROM
    scratch, each target's user 10001 and a HEALTHCHECK (also inherited from its parent stage)."""
    stages = dockerfile_stages(path)
    problems = []
    for target in TARGETS:
        stage = stages.get(target)
        if stage is None:
            problems.append(f"{path}: no stage '{target}' (FROM ... AS {target})")
            continue
        chain = [stage]
        while chain[-1]["from"] in stages:
            chain.append(stages[chain[-1]["from"]])
        user = next((s["user"] for s in chain if s["user"]), None)
        if user not in (f"{UID}", f"{UID}:{UID}"):
            problems.append(f"{path}: target {target} runs as {user!r}, not {UID}:{UID}")
        if not any(s["healthcheck"] for s in chain):
            problems.append(f"{path}: target {target} has no HEALTHCHECK")
    if "cpu" in stages and stages["cpu"]["from"] != "scratch":
        problems.append(f"{path}: target cpu is FROM {stages['cpu']['from']}, not scratch")
    return problems


def cmd_manifests(args: list[str]) -> None:
    version = cargo_version()
    problems = check_render(args[0], "cpu", version) + check_render(args[1], "gpu", version)
    problems += check_dockerfile(os.path.join(DEPLOY, "Dockerfile"))
    with open(os.path.join(DEPLOY, "compose.yaml"), encoding="utf-8") as f:
        compose = yaml.safe_load(f)
    for name, service in compose["services"].items():
        image = service.get("image") or compose.get("x-trigrasp", {}).get("image", "")
        target = (service.get("labels") or {}).get("trigrasp/variant", "")
        if target not in TARGETS:
            problems.append(f"compose.yaml: {name} has no label trigrasp/variant: cpu, gpu or software")
        elif not image.endswith(f":{version}-{target}"):
            problems.append(f"compose.yaml: {name}'s image {image} is not {version}-{target}")
    # The README quotes the skip list: the two must not drift.
    with open(README, encoding="utf-8") as f:
        text = f.read()
    if README_BEGIN not in text or README_END not in text:
        problems.append(f"deploy/README.md: no {README_BEGIN} ... {README_END} block")
    else:
        quoted = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0].strip()
        want = readme_table(read_skips())
        if quoted != want:
            problems.append("deploy/README.md's skip list differs from deploy/checkov-skips.txt; it should read:\n"
                            + want)
    for p in problems:
        print(f"FAIL: {p}", file=sys.stderr)
    if problems:
        sys.exit(1)
    print(f"manifests: namespace {NAMESPACE}, images {version}-cpu and {version}-gpu, variants cpu/gpu "
          f"disjoint, security settings, API-port-only ingress; compose images {version}-TARGET; "
          f"Dockerfile targets {', '.join(TARGETS)} (cpu FROM scratch, user {UID}, HEALTHCHECK); "
          f"README skip list in sync")


def reports(paths: list[str]):
    """Checkov's JSON reports (one object per framework; a file may hold several)."""
    decoder = json.JSONDecoder()
    for path in paths:
        with open(path, encoding="utf-8") as f:
            text = f.read()
        i = 0
        while True:
            while i < len(text) and text[i].isspace():
                i += 1
            if i >= len(text):
                break
            block, i = decoder.raw_decode(text, i)
            for report in block if isinstance(block, list) else [block]:
                if "check_type" in report:
                    yield report
                elif report.get("passed") == 0 and report.get("failed") == 0:
                    continue  # checkov's report for a framework that found nothing to scan
                else:
                    fail(f"{path}: not a checkov report: {str(report)[:200]}")


def cmd_checkov(args: list[str]) -> None:
    """Checkov ran without --skip-check: a finding listed in checkov-skips.txt counts as
    skipped, any other fails, and so does a listed ID that matched no finding (stale)."""
    skips = dict(read_skips())
    totals = {"passed": 0, "failed": 0, "skipped": 0}
    used: set[str] = set()
    failures = []
    seen = 0
    for report in reports(args):
        seen += 1
        results = report["results"]
        passed = len(results.get("passed_checks", []))
        accepted = [c for c in results.get("failed_checks", []) if c["check_id"] in skips]
        found = [c for c in results.get("failed_checks", []) if c["check_id"] not in skips]
        # Inline suppressions (checkov:skip= comments) are not this repository's way: they fail too.
        inline = results.get("skipped_checks", [])
        used.update(c["check_id"] for c in accepted)
        failures += [f"{c['check_id']} {c['check_name']}: {c['resource']} in {c['file_path']}" for c in found]
        failures += [f"{c['check_id']} skipped inline in {c['file_path']}: list it in deploy/checkov-skips.txt"
                     for c in inline]
        totals["passed"] += passed
        totals["failed"] += len(found) + len(inline)
        totals["skipped"] += len(accepted)
        print(f"checkov {report['check_type']}: {passed} passed, {len(found) + len(inline)} failed, "
              f"{len(accepted)} skipped ({', '.join(sorted({c['check_id'] for c in accepted})) or 'none'})")
    if not seen:
        fail("checkov reported nothing")
    print(f"checkov total: {totals['passed']} passed, {totals['failed']} failed, {totals['skipped']} skipped "
          f"by deploy/checkov-skips.txt")
    for f in failures:
        print(f"FAIL: checkov {f}", file=sys.stderr)
    stale = sorted(set(skips) - used)
    if stale:
        print(f"FAIL: deploy/checkov-skips.txt lists {', '.join(stale)}, which matched no finding: "
              "remove them (and from deploy/README.md)", file=sys.stderr)
    if failures or stale:
        if failures:
            print("Fix the finding, or add its ID with the reason to deploy/checkov-skips.txt and deploy/README.md.",
                  file=sys.stderr)
        sys.exit(1)


COMMANDS = {"manifests": (cmd_manifests, 2), "checkov": (cmd_checkov, -1)}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    command, nargs = COMMANDS[sys.argv[1]]
    if (nargs >= 0 and len(sys.argv) - 2 != nargs) or (nargs < 0 and len(sys.argv) < 3):
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    command(sys.argv[2:])
