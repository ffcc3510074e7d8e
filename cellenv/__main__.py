import sys

from cellenv.cli import main

sys.exit(main())
