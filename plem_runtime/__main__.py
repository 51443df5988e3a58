import sys

from plem_runtime.cli.main import main

sys.exit(main())
