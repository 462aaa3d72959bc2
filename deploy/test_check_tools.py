"""Tests of deploy/check_tools.py's Dockerfile rules (python -m unittest deploy/test_check_tools.py)."""

import os
import sys
import tempfile
import textwrap
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import check_tools  # noqa: E402

GOOD = """\
ARG BASE=debian:bookworm-slim
FROM ${BASE} AS cpu-rootfs
RUN true
FROM scratch AS cpu
COPY --from=cpu-rootfs /rootfs/ /
USER 10001:10001
HEALTHCHECK --interval=10s \\
  CMD ["/usr/local/bin/trigrasp", "probe"]
FROM ${BASE} AS vulkan
HEALTHCHECK CMD ["/usr/local/bin/trigrasp", "probe"]
FROM vulkan AS gpu
USER 10001:10001
FROM vulkan AS software
USER 10001
"""


class DockerfileRules(unittest.TestCase):
    def problems(self, text):
        with tempfile.NamedTemporaryFile("w", suffix=".Dockerfile", delete=False) as f:
            f.write(textwrap.dedent(text))
        self.addCleanup(os.unlink, f.name)
        return check_tools.check_dockerfile(f.name)

    def test_the_repository_dockerfile_passes(self):
        self.assertEqual(check_tools.check_dockerfile(os.path.join(check_tools.DEPLOY, "Dockerfile")), [])

    def test_good_passes_and_inherits_from_the_parent_stage(self):
        self.assertEqual(self.problems(GOOD), [])

    def test_a_missing_target(self):
        (p,) = self.problems(GOOD.replace("AS software", "AS soft"))
        self.assertIn("no stage 'software'", p)

    def test_root_user_and_cpu_not_from_scratch(self):
        bad = GOOD.replace("FROM scratch AS cpu", "FROM ${BASE} AS cpu").replace(
            "USER 10001\n", "USER root\n")
        problems = self.problems(bad)
        self.assertEqual(len(problems), 2, problems)
        self.assertTrue(any("target software runs as 'root'" in p for p in problems), problems)
        self.assertTrue(any("not scratch" in p for p in problems), problems)

    def test_no_healthcheck(self):
        bad = GOOD.replace('HEALTHCHECK CMD ["/usr/local/bin/trigrasp", "probe"]\n', "")
        problems = self.problems(bad)
        self.assertEqual(sorted(problems), sorted(
            [p for p in problems if "has no HEALTHCHECK" in p]))
        self.assertEqual(len(problems), 2, problems)


if __name__ == "__main__":
    unittest.main()
