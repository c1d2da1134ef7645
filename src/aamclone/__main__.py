"""``python -m aamclone``: the same as the ``aamclone`` command."""

import sys

from .cli import main

sys.exit(main())
