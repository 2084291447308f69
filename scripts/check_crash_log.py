#!/usr/bin/env python3
"""A log cut by kill -9 must be readable by the reference Python reader's default calls.

Opens the file with `mcap.reader.make_reader` (a SeekingReader for a file, which starts from
the footer) and iterates every message, as a user of the official tools would. Exits non-zero
unless at least MIN readings come back.

Usage: check_crash_log.py LOG.mcap [MIN]
"""
import sys
from collections import Counter

from mcap.reader import make_reader


def main():
    path = sys.argv[1]
    least = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    topics = Counter()
    with open(path, "rb") as f:
        for _schema, channel, _message in make_reader(f).iter_messages():
            topics[channel.topic] += 1
    readings = topics["/rad/reading"]
    if readings < least:
        sys.exit(f"{path}: make_reader recovered {readings} readings, fewer than {least}: {dict(topics)}")
    print(f"{path}: make_reader recovered {sum(topics.values())} messages, {readings} readings")


if __name__ == "__main__":
    main()
