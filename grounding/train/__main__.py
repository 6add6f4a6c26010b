import sys

from grounding.train.trainer import main

sys.exit(main())
