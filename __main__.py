"""`python -m factorynav`: the same command line as the `factorynav` console script.

This file is the only module of the `factorynav` package itself (setuptools maps the package onto
the repository root and each role folder onto its subpackage; see pyproject.toml)."""

import sys

from factorynav.benchmark.cli import main

if __name__ == "__main__":
    sys.exit(main())
