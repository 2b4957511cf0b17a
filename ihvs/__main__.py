"""``python -m ihvs``: the same as the ``ihvs`` command."""

import sys

from ihvs.cli import main

sys.exit(main())
