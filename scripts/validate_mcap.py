#!/usr/bin/env python3
"""Independent check of radloc's MCAP logs with the reference Python reader.

Reads each file with the non-seeking reader and CRC validation (every chunk and the data
section), validates every message against the JSON Schema embedded in the file, and checks
that every radloc channel is present. Exits non-zero with a message on the first failure.

Usage: validate_mcap.py LOG.mcap [LOG.mcap ...]
"""
import json
import sys

import jsonschema
from mcap.reader import NonSeekingReader

CHANNELS = {
    "/rad/reading": "rad.Reading",
    "/rad/rejected": "rad.RejectedInput",
    "/robot/pose": "foxglove.PoseInFrame",
    "/robot/path": "foxglove.PosesInFrame",
    "/estimator/particles": "foxglove.PointCloud",
    "/estimator/heatmap": "foxglove.Grid",
    "/estimator/candidates": "foxglove.SceneUpdate",
    "/estimator/candidates_raw": "rad.Candidates",
    "/estimator/resolved": "rad.Sources",
    "/estimator/stats": "rad.Stats",
    "/console/params": "rad.ParamChange",
    "/console/commands": "rad.Command",
    "/console/log": "foxglove.Log",
}


def check(path):
    validators = {}
    counts = {}
    seen = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                raise SystemExit(f"{path}: {channel.topic}: encodings {schema.encoding}/{channel.message_encoding}")
            seen[channel.topic] = schema.name
            if schema.id not in validators:
                validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
            body = json.loads(message.data)
            errors = sorted(validators[schema.id].iter_errors(body), key=str)
            if errors:
                raise SystemExit(f"{path}: {channel.topic} message {message.sequence}: {errors[0].message}")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    missing = [t for t in CHANNELS if t not in seen]
    if missing:
        raise SystemExit(f"{path}: channels without messages: {', '.join(missing)}")
    wrong = [t for t, s in seen.items() if CHANNELS.get(t) not in (None, s)]
    if wrong:
        raise SystemExit(f"{path}: wrong schema on {', '.join(wrong)}")
    total = sum(counts.values())
    print(f"{path}: OK, {total} messages valid on {len(counts)} channels, CRCs checked")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    for p in sys.argv[1:]:
        check(p)
