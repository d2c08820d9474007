"""`python -m gcs.sinks.zenoh`: the telemetry viewer (see `gcs.sinks.zenoh.viewer`)."""

import sys

from gcs.sinks.zenoh.viewer import main

sys.exit(main())
