"""``python -m runs.bench.stability``: run the stability map (see :mod:`runs.bench.stability`)."""
import sys

from runs.bench.stability import main

sys.exit(main())
