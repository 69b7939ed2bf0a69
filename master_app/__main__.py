"""``python -m master_app``: the master program (see :mod:`common.rt_node`)."""

import sys

from common.rt_node import main

if __name__ == "__main__":
    sys.exit(main("master"))
