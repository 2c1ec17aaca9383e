import sys

from bipedsym.cli import main

sys.exit(main())
