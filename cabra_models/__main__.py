"""``python -m cabra_models``: the command line of :mod:`cabra_models.cli`."""
import sys

from cabra_models.cli import main

if __name__ == "__main__":
    sys.exit(main())
