import sys

from heliform.cli import main

sys.exit(main())
