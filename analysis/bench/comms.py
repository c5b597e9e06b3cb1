"""The communication benchmarks, between processes over Zenoh on loopback.

``searchtrack bench comms``: the comms layer against raw zenoh-python (throughput and round
trip), and the cost of signing each kind of message. ``searchtrack bench liveliness``: how
fast a crash is noticed, SIGKILL to the liveliness token's DELETE.
"""

from __future__ import annotations

import os

__all__ = ["bench_comms", "bench_liveliness", "format_comms_table", "format_liveliness_table"]


def bench_comms(messages: int = 2000, pings: int = 300) -> dict:
    """Comms layer vs raw zenoh-python between two processes (see comms/zenoh_bench.py)."""
    from analysis.launch.orchestrator import free_port
    from comms.codec import new_run
    from comms.keys import make_keyrings
    from comms.zenoh_bench import bench_transport, codec_costs

    run, key = new_run()
    res = bench_transport(free_port(), run, key, messages, pings)
    # the two ways of signing (comms.auth), in this process: each kind's encode and decode
    res["auth"] = {"hmac": codec_costs(run, key, number=1000),
                   "ed25519": codec_costs(run, make_keyrings(2)[1], number=300)}
    res.update({"benchmark": "comms", "messages": messages, "pings": pings,
                "cores": os.cpu_count()})
    return res


def format_comms_table(r: dict) -> str:
    """The comms benchmark as text."""
    lines = [f"echo between two processes over Zenoh on loopback, {r['comms']['bytes']}-byte "
             f"plan messages ({r['cores']} cores)",
             f"{'path':>12} {'msgs/s':>10} {'RTT [ms]':>9}"]
    for name in ("comms", "raw"):
        lines.append(f"{name:>12} {r[name]['msgs_per_s']:>10.0f} {r[name]['rtt_ms']:>9.3f}")
    lines.append(f"comms / raw: throughput {r['throughput_ratio']:.2f}, "
                 f"round trip {r['rtt_ratio']:.2f} (the echo signs with HMAC)")
    if "auth" in r:
        h, e = r["auth"]["hmac"], r["auth"]["ed25519"]
        lines.append("signing (comms.auth), per message in this process [us]: encode / decode, "
                     "and bytes")
        lines.append(f"{'kind':>14} {'hmac':>15} {'ed25519':>15} {'bytes':>11}")
        for kind in h["encode_us"]:
            lines.append(f"{kind:>14} {h['encode_us'][kind]:>7.1f} / {h['decode_us'][kind]:<5.1f}"
                         f" {e['encode_us'][kind]:>7.1f} / {e['decode_us'][kind]:<5.1f} "
                         f"{h['bytes'][kind]:>5} / {e['bytes'][kind]:<5}")
    return "\n".join(lines)


def bench_liveliness(kills: int = 20) -> dict:
    """How fast a crash is noticed: SIGKILL to the token's DELETE (comms/zenoh_bench.py)."""
    from analysis.launch.orchestrator import free_port
    from comms.codec import new_run
    from comms.zenoh_bench import bench_liveliness as measure

    return {"benchmark": "liveliness", "cores": os.cpu_count(),
            "directions": measure(free_port, new_run()[0], kills)}


def format_liveliness_table(r: dict) -> str:
    """The liveliness benchmark as text."""
    lines = [f"crash detection by Zenoh liveliness on loopback: SIGKILL to the token's DELETE "
             f"({r['cores']} cores)",
             f"{'direction':>34} {'kills':>6} {'median [ms]':>12} {'p95 [ms]':>9} "
             f"{'max [ms]':>9}"]
    for name, d in r["directions"].items():
        lines.append(f"{name:>34} {d['kills']:>6} {d['median_ms']:>12.1f} {d['p95_ms']:>9.1f} "
                     f"{d['max_ms']:>9.1f}")
    return "\n".join(lines)
