"""``python -m geoloc`` (and ``torchrun -m geoloc``) run the ``geoloc`` command."""

import sys

from geoloc.cli import main

sys.exit(main())
