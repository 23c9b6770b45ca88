"""``python -m fe_strategy_ros.cli``: the ``fe-strategy`` CLI."""

import sys

from fe_strategy_ros.cli.main import main

sys.exit(main())
