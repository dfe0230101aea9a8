"""Publishes known traffic over LCM (PyPI lcm) for the `cdsp spy` tests.

usage: publish.py URL PLAN_FILE

PLAN_FILE is JSON: {"streams": [{"channel": NAME, "hz": RATE, "payloads": [HEX, ...]}, ...]}.
Stream k publishes its payloads in order, payload i at t0 + i / hz (t0 the common start), so the
streams interleave as real publishers at those rates would. Deadlines are absolute: a late message
does not shift the ones after it. Prints one JSON line per stream when done:
{"channel": NAME, "sent": N, "first": T, "last": T} (T in seconds since t0).
"""

import heapq
import json
import sys
import time

import lcm


def main():
    url, plan_file = sys.argv[1], sys.argv[2]
    with open(plan_file) as f:
        plan = json.load(f)
    lc = lcm.LCM(url)
    streams = [(s["channel"], float(s["hz"]), [bytes.fromhex(p) for p in s["payloads"]]) for s in plan["streams"]]
    queue = [(0.0, k, 0) for k in range(len(streams))]
    heapq.heapify(queue)
    sent = [[0, None, None] for _ in streams]
    t0 = time.monotonic()
    while queue:
        due, k, i = heapq.heappop(queue)
        while True:
            wait = t0 + due - time.monotonic()
            if wait <= 0:
                break
            time.sleep(min(wait, 0.002))
        channel, hz, payloads = streams[k]
        lc.publish(channel, payloads[i])
        now = time.monotonic() - t0
        s = sent[k]
        s[0] += 1
        s[1] = now if s[1] is None else s[1]
        s[2] = now
        if i + 1 < len(payloads):
            heapq.heappush(queue, ((i + 1) / hz, k, i + 1))
    for (channel, _, _), (n, first, last) in zip(streams, sent):
        print(json.dumps({"channel": channel, "sent": n, "first": first, "last": last}), flush=True)


if __name__ == "__main__":
    main()
