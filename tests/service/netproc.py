"""`python -m tests.service.netproc ARGS...`: the real `mail-lfd` command line, with the
service-test stage kinds (`tests/service/stages.py`) registered first.

Tests that must start the service as separate commands (inside a network namespace, with
`ip netns exec`, or with a zenoh config file) run this instead of `mail-lfd`, so orchestrator and
workers know the `svctest_*` kinds. Run it from the repository root.
"""

from __future__ import annotations

import sys

import tests.service.stages  # noqa: F401  (registers the svctest_* kinds)
from orchestrator.cli import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
