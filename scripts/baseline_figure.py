"""Snakemake entry point of rule baseline_figure (one query's review sheet) and of rule
baseline_figure_batch (the sheets of a batch's queries, refine.group_size > 1, with one renderer and one set
of networks, into its folder as <query>.jpg); see refpose.baselines.review. In a batch a query whose sheet
raises gets a sheet saying why, and the batch goes on."""

import contextlib
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import torch

from refpose import io
from refpose.baselines.review import error_sheet, review_sheet
from refpose.names import from_wildcard
from refpose.refine import RefineConf, make_refiner
from refpose.smk import rule_log

log = logging.getLogger("refpose.baselines")

with rule_log(snakemake):
    torch.set_num_threads(snakemake.threads)
    inp, p, out = snakemake.input, snakemake.params, snakemake.output
    batch = "batch" in out.keys()
    lists = {k: (list(inp[k]) if batch else [inp[k]]) for k in ("initial", "refined", "sift", "learned")}
    images = list(p.image) if batch else [p.image]
    refiner = make_refiner(inp.mesh, RefineConf.from_conf(p.refine))  # one mesh load for the job's sheets
    with io.atomic_dir(out.batch) if batch else contextlib.nullcontext() as folder:
        outs = [Path(folder) / f"{q}.jpg" for q in p.queries] if batch else [out[0]]
        for i, (image, out_file) in enumerate(zip(images, outs, strict=True)):
            name = from_wildcard(p.queries[i] if batch else snakemake.wildcards.query)
            try:
                initial = io.read_json(lists["initial"][i])
                name = initial["query"]
                sheet = review_sheet(
                    image,
                    initial,
                    io.read_json(lists["refined"][i]),
                    {m: io.read_json(lists[m][i]) for m in ("sift", "learned")},
                    inp.mesh,
                    refiner=refiner,
                )
            except Exception as e:
                if not batch:
                    raise
                log.warning(f"{name}: no review sheet ({type(e).__name__}: {e})", exc_info=True)
                sheet = error_sheet(name, f"error in the batch job: {type(e).__name__}: {e}")
            io.write_image(out_file, sheet, quality=88)
            log.info(f"{name}: review sheet ({i + 1}/{len(outs)})")
