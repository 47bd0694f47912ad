"""``python -m ego3rt`` (also what ``torchrun -m ego3rt train ...`` runs)."""

import sys

from ego3rt.cli import main

sys.exit(main())
