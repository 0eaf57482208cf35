"""``python -m dsa_mj.cli`` is ``dsa-mj``."""

import sys

from dsa_mj.cli.main import main

sys.exit(main())
