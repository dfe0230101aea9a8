#!/usr/bin/env python3
"""Reads an MCAP file with the PyPI `mcap` package (an independent reader of what
`cdsp log export --mcap` writes) and prints it as JSON on stdout:

  {"messages": [{"topic", "log_time", "publish_time", "sequence", "schema", "schema_encoding",
                 "message_encoding", "metadata", "msg"}, ...],   # in file order
   "schemas": {NAME: SCHEMA (parsed JSON)},
   "channel_counts": {TOPIC: N}}                                  # from the summary's statistics

Usage: mcap_dump.py FILE.mcap
"""

import json
import sys

from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages, schemas = [], {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                raise ValueError("unexpected encodings %r %r" % (schema.encoding, channel.message_encoding))
            schemas[schema.name] = json.loads(schema.data)
            messages.append({
                "topic": channel.topic,
                "log_time": message.log_time,
                "publish_time": message.publish_time,
                "sequence": message.sequence,
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
                "metadata": dict(channel.metadata),
                "msg": json.loads(message.data),
            })
        counts = {}
        for cid, n in summary.statistics.channel_message_counts.items():
            topic = summary.channels[cid].topic
            counts[topic] = counts.get(topic, 0) + n
    json.dump({"messages": messages, "schemas": schemas, "channel_counts": counts}, sys.stdout)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
