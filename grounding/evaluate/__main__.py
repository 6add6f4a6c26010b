import sys

from grounding.evaluate.metrics import main

sys.exit(main())
