"""`python -m studies.study`: the same as `handover study` (studies/study/cli.py)."""
import sys

from studies.study.cli import main

if __name__ == "__main__":
    sys.exit(main())
