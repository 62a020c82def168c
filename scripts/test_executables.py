"""Prints the test executables of one crate from `cargo test --no-run --message-format=json` on stdin.

Usage: cargo test --no-run --message-format=json | python3 scripts/test_executables.py crates/NAME
"""
import json
import os
import sys

crate_dir = os.path.abspath(sys.argv[1]) + os.sep
for line in sys.stdin:
    try:
        msg = json.loads(line)
    except json.JSONDecodeError:
        continue
    if msg.get("reason") != "compiler-artifact" or not msg.get("executable"):
        continue
    if not msg.get("profile", {}).get("test"):
        continue
    if os.path.abspath(msg["target"]["src_path"]).startswith(crate_dir):
        print(msg["executable"])
