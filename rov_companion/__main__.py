import sys

from rov_companion.cli import main

sys.exit(main())
