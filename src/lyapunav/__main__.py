import sys

from lyapunav.cli import main

sys.exit(main())
