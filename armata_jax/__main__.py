"""``python -m armata_jax``: the ``armata`` command."""

import sys

from armata_jax.cli import main

if __name__ == "__main__":
    sys.exit(main())
