"""``python -m harness.evaluate RUN_DIR OUT_DIR``: the evaluator's command line (harness.evaluate.cli)."""

import sys

from harness.evaluate.cli import main

sys.exit(main())
