import sys

from navscore_ros.cli import main

sys.exit(main())
