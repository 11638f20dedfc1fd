"""`python -m integer_ros VERB ...` (also what torchrun launches)."""

import sys

from integer_ros.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
