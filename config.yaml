# refpose workflow configuration (validated against schemas/config.schema.yaml).
#
# `dataset` picks which entry of `datasets` a plain `snakemake --cores 2` builds; override it on the
# command line:  snakemake --cores 2 --config dataset=synthtown_tiny
dataset: synthtown

datasets:
  # The embedded default: a synthetic town rendered by day and by night, with ground truth.
  synthtown:
    synthetic:
      preset: default     # refpose.synthetic.town.PRESETS
      seed: 0
      save_depth: false   # also write ground_truth/depth/<image>.npz (large)
  # A dozen small database images and three night queries: runs end to end in CI.
  synthtown_tiny:
    synthetic:
      preset: tiny
      seed: 1
      save_depth: true
  # Your own dataset: a folder data/<name>/ in the input layout of DESIGN.md, e.g.
  # aachen: {}

# The settings below are those a user is expected to change. Every key, its meaning and its default
# (the library's: see the schema's header) is in schemas/config.schema.yaml; a key left out takes its
# default. Thread counts are not set here: they are each rule's `threads` (e.g. --set-threads mvs_depth=8,
# or a profile), and the code gets them.

# Byte-identical outputs from the same inputs: COLMAP seeded and on one thread, the Poisson mesh on one thread
# (docs/determinism.md: what it costs). auto: on for the synthetic presets, off for your own datasets.
reproducible: auto

# Structure from motion (pycolmap, CPU SIFT). Database images with db_intrinsics.txt keep those cameras.
sfm:
  max_num_features: 2048          # SIFT per image: 2048 registers as many images as 4096 on synthtown, in 40 % of the time
  exhaustive_max_images: 150      # match all pairs up to this many database images; retrieval pairs above
  retrieval_num_images: 30
  refine_intrinsics: false
  align_max_error_m: 0.5          # how far (metres) a camera may be from its known centre in scale_reference.txt
  sequence_overlap: 5             # sequence frames matched with this many successors
  remove_alignment_outliers: true   # de-register database images farther than align_max_error_m from their known centre
  keypoint_adjustment: true       # each 3D point's observations moved onto one reference patch before a final bundle adjustment ...
  final_ba_cauchy_px: 0.5         # ... with this Cauchy loss, to convergence: database cameras 1.01 -> 0.55 cm, 0.046 -> 0.015 deg on synthtown (docs/sfm.md)
  extend_base_poses: auto         # fixed | adjusted | auto (adjusted for a built base model, fixed for a given base_model/): sequence frames 2.58 -> 0.55 cm on synthtown

# Dense reconstruction: depth maps of all registered day views (a CPU plane sweep: coarse-to-fine, NCC,
# SGM; or COLMAP's PatchMatch where pycolmap has CUDA), fusion, screened Poisson trimmed to the data.
mvs:
  backend: auto          # auto | cpu | colmap
  max_image_size: 512    # long side of the views used for stereo
  num_sources: 6         # source views per view (the best 2 count at each pixel)
  coarse_planes: 96      # fronto-parallel planes of the coarse sweep
  plane_families: true   # also sweep planes along the ground and the main facade directions
  cost: ncc              # ncc | census | both
  propagation: true      # second pass: depths from the source views' maps and from local planes nearby
  propagation_passes: 1  # over all views, each from the previous pass's maps (2: a little more complete, much slower)
  min_consistent: 1      # views that must confirm a depth in fusion ...
  max_rel_depth: 0.01    # ... within this relative depth difference
  voxel: 0.03            # metres
  plane_fill: false      # true: fill the holes of large planes (weak walls, the street): completeness 0.859 -> 0.905 on synthtown, but the refinement's floor 1.01 -> 1.36 cm (docs/mvs.md, 2026-12-25)
  plane_max_texture: 0    # with plane_fill, fill only where the views see a flat image (grey-level std in 7x7 at most this; 2: 0.880 completeness, floor 1.18 cm against 1.01 without the fill; docs/mvs.md)
  plane_max_colour_spread: 0  # with plane_fill, fill only where the views agree on the colour (chromaticity spread x255 at most this; 1 keeps the weak walls and drops most points >30 cm off; refinement not yet measured, docs/mvs.md)
  poisson_depth: 11
  trim_distance: 0.10    # metres
  outlier_neighbours: 0  # 8: drop fused points with no 8 others within outlier_radius_m (0.12 m) before Poisson: accuracy p90 0.19 -> 0.09 m, completeness 0.86 -> 0.81 (docs/mvs.md)
  max_faces: 2000000
  texture: true          # render a texture baked from the best-facing day views (rule mesh_texture), not the vertex colours
  texel_m: 0.015         # metres per texel on the surface
  texture_max_square: 48
  texture_max_atlas_px: 16384
  texture_visibility_stride: 2
  texture_occlusion_tolerance: 0.03
  texture_blend_views: 1         # a face's texels blend its this many best views, weighted by pixels x weight (docs/refine.md)
  texture_pose_sigma_m: 0.005   # metres; prefer well-registered views for the texture: pixels x 1/(1 + (sigma/this)^2) (0: off; docs/refine.md)

# Sensitivity to the initial pose (the paper's Fig. 14), its own target: snakemake --cores 2 sensitivity
sensitivity:
  trials: 10     # random directions per cell of the grid (rotations_deg x positions_m; the paper used 50)
  queries: 4
  stop_position_m: 0.05   # a start stops once an iteration moves it less than this and ...
  stop_rotation_deg: 0.2  # ... turns it less than this (null: refine.stop_*, as refine_query); success is 0.25 m / 1 deg
  cells_per_job: 25  # 25: a job per query, the mesh and networks loaded once; 1: a job per query and cell (profiles/slurm, for a cluster)

# Initial poses of the night queries: from initial_poses.txt ("given") or from the registered pose of
# the day photo taken beside the query (day_night_pairs.txt); `prefer` decides when a query has both.
initial:
  prefer: given

refine:
  features: xfeat        # xfeat | xfeat+lighterglue | disk+lightglue | aliked+lightglue | sift | d2net
  fallback_features: aliked+lightglue   # tried only on a query that `features` fails (null: none)
  d2net_weights: null    # path of D2-Net's d2_tf.pth, for features: d2net (no weights ship on PyPI)
  renderer: pyrender     # pyrender | raycast
  num_iterations: 5
  min_effective_inliers: 10   # accepted with more than this many (one per 50 x 50 px cell)
  ransac_max_error_px: 6.0
  select: best                # final pose: the iteration with the most effective inliers (best) or the last
  refine_focal_length: false
  refine_extra_params: false
  group_size: 4               # queries per job of the per-query stages, in list order (1: one job per query; more: one mesh and network load per batch, docs/scaling.md)
  tiles: false                # render from the mesh's tiles the view reaches (results/<ds>/mesh/tiles/, docs/scaling.md)
  views: [mesh]               # renderings matched each iteration: [mesh], [invsfm] or [mesh, invsfm] (docs/invsfm.md)

# invSfM rendering from the SfM points (docs/invsfm.md): trained by rule invsfm_train only when
# refine.views names invsfm.
invsfm:
  train_minutes: 10      # wall-clock budget of the training loop
  long_side: 256         # the network's grid (long side, pixels)

# Registration baselines (the paper's Sect. 5.3): each night query registered directly against the model
# with COLMAP SIFT and with learned features, accepted with the refine thresholds above.
baselines:
  num_covisible: 20                   # the day photo plus the 20 model images sharing most 3D points with it
  learned_features: null              # null: refine.features (as the paper, D2-Net in both); e.g. aliked+lightglue; d2net: with refine.d2net_weights

# The uncertainty of every refined pose, from its final inliers (the paper's Sect. 4).
uncertainty:
  sampling_fractions: [0.1, 0.3, 0.5, 0.9]   # the paper's; each with `draws` random subsets
  draws: 50
  compare_features: aliked+lightglue   # each query refined once more with these features; the difference is an estimate (null: not run)
  reported: sampling_0.1/median   # the estimate reported as each query's uncertainty (bounds 21 of 23 on synthtown) ...
  reported_multiple: 1.0       # ... times this (gt/uncertainty.json: which bounds the truth on synthtown)

# Scoring localization results against the reference poses (docs/evaluate.md). Name your result files here:
# rule evaluate scores each against the refined poses into results/<ds>/evaluation/submissions/, e.g.
#   submissions: {my_method: submissions/my_method.txt}   (or: --config 'evaluate={submissions: {...}}')
# On a dataset with ground truth, results/<ds>/evaluation/table1.md is the paper's Table 1 on the twin.
evaluate:
  submissions: {}
  dcre_stride: 8         # DCRE points: every 8th pixel of the rendering at the reference pose (1: all)
