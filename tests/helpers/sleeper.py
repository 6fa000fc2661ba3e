"""Test child for the supervisor: writes to stderr, sleeps, exits with a code (or hangs ignoring SIGTERM)."""
import argparse
import signal
import sys
import time

p = argparse.ArgumentParser()
p.add_argument("--seconds", type=float, default=60.0)
p.add_argument("--code", type=int, default=0)
p.add_argument("--ignore-term", action="store_true")
a = p.parse_args()
if a.ignore_term:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
for i in range(30):
    print(f"sleeper line {i}", file=sys.stderr)
print("sleeper: last words", file=sys.stderr, flush=True)
time.sleep(a.seconds)
sys.exit(a.code)
