import sys

from xcontrol.cli import main

sys.exit(main())
