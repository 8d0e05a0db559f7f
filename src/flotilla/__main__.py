"""``python -m flotilla``: the ``flotilla`` command."""

import sys

from flotilla._entry import main

if __name__ == "__main__":
    sys.exit(main())
