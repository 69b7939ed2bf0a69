"""``python -m netem``: run the delay relay (same options as ``teleop relay``)."""

import sys

from netem.relay_cli import main

sys.exit(main())
