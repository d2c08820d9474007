"""Test helper run in its own process: publish raw payloads (hex args) on KEYEXPR, listening on ENDPOINT.

usage: zenoh_raw_pub.py ENDPOINT KEYEXPR HEX [HEX...]
Waits (max 10 s) for a subscriber, sends each payload 50 ms apart, lingers 0.5 s, exits.
"""

import sys
import time

from bci_adapters.zenoh_adapter import CommandPublisher

endpoint, key, *payloads = sys.argv[1:]
with CommandPublisher(key, listen=[endpoint]) as pub:
    print("matched" if pub.wait_for_subscriber(10.0) else "unmatched", flush=True)
    for hx in payloads:
        pub.publish_raw(bytes.fromhex(hx))
        time.sleep(0.05)
    time.sleep(0.5)
