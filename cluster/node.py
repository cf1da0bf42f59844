"""``ray start`` for one more Ray node on this same machine, kept on the loopback address.

    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 ray start --head --port=6390 --num-cpus=2
    python -m cluster.node start --address=127.0.0.1:6390 --num-cpus=2

Ray 2.60's ``ray start --address=127.0.0.1:PORT`` rewrites a loopback address into the machine's
outward-facing one before it connects, so a second node on one machine would talk over that
address (and fail against a head that listens on 127.0.0.1 only). This runs Ray's own ``ray``
command line with that one rewrite left out: a loopback address stays 127.0.0.1. On a real
cluster, use plain ``ray start`` (docs/RAY.md).
"""
from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    import ray._private.services as services
    from ray._common.network_utils import is_localhost
    from ray.scripts.scripts import main as ray_main

    resolve = services.resolve_ip_for_localhost
    services.resolve_ip_for_localhost = \
        lambda host: "127.0.0.1" if is_localhost(host) else resolve(host)
    sys.argv = ["ray", *(sys.argv[1:] if argv is None else argv)]
    ray_main()


if __name__ == "__main__":
    main()
