"""`python -m ewh_control.launch`: the one-loop launcher (`simulate`)."""

import sys

from ewh_control.launch.single import main

sys.exit(main())
