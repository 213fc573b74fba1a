import sys

from shoulder_opt.cli import main

sys.exit(main())
