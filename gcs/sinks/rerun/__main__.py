"""`python -m gcs.sinks.rerun [PATH]`: regenerate the shipped blueprint (default docs/brainpilot.rbl)."""

import sys

from gcs.sinks.rerun.layout import BLUEPRINT_PATH, save_blueprint

print(save_blueprint(sys.argv[1] if len(sys.argv) > 1 else BLUEPRINT_PATH))
