"""``python -m torchgeom``: the command line of :mod:`torchgeom.cli`."""

from torchgeom.cli import main

raise SystemExit(main())
