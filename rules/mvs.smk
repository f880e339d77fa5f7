# Dense reconstruction: depth maps of the day views (CPU plane sweep, or COLMAP's PatchMatch with CUDA),
# fusion into a coloured point cloud, a trimmed screened-Poisson mesh.


rule mvs_depth:
    input:
        unpack(lambda w: model_images(w.ds, plan(w.ds).model_images)),
        extended="results/{ds}/sfm/extended",
    output:
        work=directory("results/{ds}/mvs"),
        report="results/{ds}/mesh/depth_report.json",
    log:
        "logs/{ds}/mvs_depth.log",
    benchmark:
        "benchmarks/{ds}/mvs_depth.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 2
    resources:
        mem_mb=mem_mb("mvs_depth"),
        runtime=runtime("mvs_depth"),
    params:
        images=lambda w: image_root(w.ds),
        conf=lambda w: mvs_params("depth"),
    script:
        "../scripts/mvs_depth.py"


rule mvs_fuse:
    input:
        work="results/{ds}/mvs",
        depth_report="results/{ds}/mesh/depth_report.json",
    output:
        fused="results/{ds}/mesh/fused.ply",
        report="results/{ds}/mesh/fusion_report.json",
    log:
        "logs/{ds}/mvs_fuse.log",
    benchmark:
        "benchmarks/{ds}/mvs_fuse.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 2
    resources:
        mem_mb=mem_mb("mvs_fuse"),
        runtime=runtime("mvs_fuse"),
    params:
        conf=lambda w: mvs_params("fuse"),
    script:
        "../scripts/mvs_fuse.py"


rule mvs_mesh:
    input:
        fused="results/{ds}/mesh/fused.ply",
        reports=["results/{ds}/mesh/depth_report.json", "results/{ds}/mesh/fusion_report.json"],
    output:
        mesh="results/{ds}/mesh/mesh.ply",
        stats="results/{ds}/mesh/stats.json",
    log:
        "logs/{ds}/mvs_mesh.log",
    benchmark:
        "benchmarks/{ds}/mvs_mesh.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    # a reproducible run meshes on one thread (refpose.reproducible.colmap_threads): the other core is free
    threads: lambda w: 1 if reproducible(w.ds) else 2
    resources:
        mem_mb=mem_mb("mvs_mesh"),
        runtime=runtime("mvs_mesh"),
    params:
        reproducible=lambda w: reproducible(w.ds),
        conf=lambda w: mvs_params("mesh"),
    script:
        "../scripts/mvs_mesh.py"


rule mesh_texture:
    """A texture for the mesh from the best-facing day view of each face (refpose.mvs.texture;
    mvs.texture): textured.ply (the mesh with per-face texture coordinates) and texture.png, which the
    refinement renders instead of the vertex colours; a figure of one view rendered both ways."""
    input:
        unpack(lambda w: model_images(w.ds, plan(w.ds).model_images)),
        mesh="results/{ds}/mesh/mesh.ply",
        extended="results/{ds}/sfm/extended",
    output:
        mesh="results/{ds}/mesh/textured.ply",
        texture="results/{ds}/mesh/texture.png",
        report="results/{ds}/mesh/texture_report.json",
        figure=report(
            "results/{ds}/figures/texture.png",
            caption="../report/texture.rst",
            category="Mesh",
            labels={"dataset": "{ds}", "figure": "vertex colours against the texture"},
        ),
    log:
        "logs/{ds}/mesh_texture.log",
    benchmark:
        "benchmarks/{ds}/mesh_texture.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    # one thread: on 2 cores a 2-thread job waits until two jobs end together (2.4 min after mvs_mesh in the
    # 2026-12-25 demo), and its second thread saved 2.6 of 44 s (the same texture: docs/scaling.md)
    threads: 1
    resources:
        mem_mb=mem_mb("mesh_texture"),
        runtime=runtime("mesh_texture"),
    params:
        images=lambda w: image_root(w.ds),
        conf=lambda w: mvs_params("texture"),
    script:
        "../scripts/mesh_texture.py"


rule mesh_tiles:
    """The mesh cut into tiles on a grid (refpose.render.tiles; refine.tiles): the tiles' PLY files and
    index.json (each tile's cell, bounds, file, face and vertex counts, and its coarser levels of detail);
    with mvs.texture the textured mesh's tiles and its atlas."""
    input:
        unpack(render_mesh),
    output:
        tiles=directory("results/{ds}/mesh/tiles"),
    log:
        "logs/{ds}/mesh_tiles.log",
    benchmark:
        "benchmarks/{ds}/mesh_tiles.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    resources:
        mem_mb=mem_mb("mesh_tiles"),
        runtime=runtime("mesh_tiles"),
    params:
        tile_size_m=SCALE.tile_size_m,
        lod_voxel_m=SCALE.tile_lod_voxel_m,
        lod_levels=SCALE.lod_levels(),
    script:
        "../scripts/mesh_tiles.py"
