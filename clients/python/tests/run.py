"""Runs the client's tests verbosely and lists every skipped test with its reason.

    python clients/python/tests/run.py [--require-integration]

``--require-integration`` fails the run when an integration test was skipped (as
``run-tests.sh`` uses it, with a live server). Exit status 0 only when every test that ran passed.
"""

from __future__ import annotations

import os
import sys
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv) -> int:
    try:
        import trigrasp_client
    except ImportError:  # not installed: test the source tree
        sys.path.insert(0, os.path.join(os.path.dirname(HERE), "src"))
        import trigrasp_client
    print(f"testing trigrasp_client {trigrasp_client.__version__} from {trigrasp_client.__file__}")
    require_integration = "--require-integration" in argv
    suite = unittest.TestLoader().discover(HERE, pattern="test_*.py", top_level_dir=HERE)
    ids = list(_ids(suite))  # the suite forgets its tests as they run
    result = unittest.TextTestRunner(verbosity=2, stream=sys.stdout, resultclass=_Result).run(suite)
    if result.skipped:
        print(f"\n{len(result.skipped)} test(s) skipped, so NOT run:")
        for test, reason in result.skipped:
            print(f"  {test.id()}: {reason}")
    ok = result.wasSuccessful()
    if require_integration:
        integration = [i for i in ids if i.startswith("test_integration.")]
        skipped = {t.id() for t, _ in result.skipped}
        ran = [i for i in integration if i in result.started and i not in skipped]
        if not integration or len(ran) < len(integration):
            print("FAIL: --require-integration, but the integration tests did not all run")
            ok = False
        else:
            print(f"{len(ran)} integration tests ran against {os.environ.get('TRIGRASP_URL')}")
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


class _Result(unittest.TextTestResult):
    """Also remembers which tests started (a failed setUpClass starts none of its class)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.started = set()

    def startTest(self, test):
        self.started.add(test.id())
        super().startTest(test)


def _ids(suite):
    for item in suite:
        if isinstance(item, unittest.TestSuite):
            yield from _ids(item)
        elif item is not None:
            yield item.id()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
