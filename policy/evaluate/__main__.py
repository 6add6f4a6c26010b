import sys

from policy.evaluate.cli import main

sys.exit(main())
