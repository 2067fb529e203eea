"""Which `pipeline table` columns' stages re-key when one project module's code changes
(decision 0247), computed statically: every column's plan under the current code, then with
that module's code hash perturbed, as any edit of its syntax tree would perturb it. Nothing is
written or run.

Usage: python bench/rekey.py [--module stages.detection.extent] [--stages finetune,decode,score]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from artifacts.codehash import CodeHasher
    from pipeline.config import load_config
    from pipeline.plan import plan
    from pipeline.registry import load_table
    from pipeline.table import PAPER_VARIANTS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--module", default="stages.detection.extent", help="the module edited")
    ap.add_argument("--stages", default="finetune,decode,score", help="the stages to report")
    args = ap.parse_args()
    stages = args.stages.split(",")

    class Edited(CodeHasher):
        def _analyse(self, module, path, is_package):
            digest, imports = super()._analyse(module, path, is_package)
            return (digest[::-1] if module == args.module else digest), imports

    table = load_table()

    def keys(hasher):
        out = {}
        for v in PAPER_VARIANTS:
            cfg = load_config(None, list(v.overrides), model=table.config_model,
                              default=table.profile).config
            p = plan(cfg, table, hasher)
            out[v.name] = {s: p[s].key for s in stages if s in p}
        return out

    before, after = keys(CodeHasher(None)), keys(Edited(None))
    moved = {v: [s for s in before[v] if before[v][s] != after[v][s]] for v in before}
    for v, ss in moved.items():
        print(f"{v:<22} {', '.join(ss) or '-'}")
    print(json.dumps({"module": args.module, "re-keyed": moved}))


if __name__ == "__main__":
    main()
