import sys

from payload_app.cli import main

sys.exit(main())
