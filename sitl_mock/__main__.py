"""``python -m sitl_mock``: one mock vehicle (see :mod:`sitl_mock.cli`)."""

import sys

from sitl_mock.cli import main

sys.exit(main())
