import sys

from policy.train.trainer import main

sys.exit(main())
