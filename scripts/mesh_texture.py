"""Snakemake entry point of rule mesh_texture (see refpose.mvs.texture.texture_mesh)."""

import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.mvs.conf import step_confs
from refpose.mvs.texture import texture_mesh
from refpose.smk import rule_log

with rule_log(snakemake):
    inp, out = snakemake.input, snakemake.output
    (conf,) = step_confs("texture", snakemake.params.conf)
    report = texture_mesh(
        inp.mesh,
        Path(inp.extended),
        Path(snakemake.params.images),
        out.mesh,
        out.texture,
        conf,
        figure_path=out.figure,
        threads=snakemake.threads,
    )
    io.write_json(out.report, report)
