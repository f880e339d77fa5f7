# The defaults here repeat the library's, their one home: refpose.sfm.conf.SfmConf (sfm), the dataclasses
# of refpose.mvs.conf.STEP_CONFS (mvs), refpose.refine.RefineConf (refine),
# refpose.initial.InitialConf (initial), refpose.baselines.BaselineConf (baselines), refpose.uncertainty.UncertaintyConf (uncertainty), refpose.sensitivity.SensitivityConf (sensitivity), refpose.evaluate.conf.EvaluateConf (evaluate), refpose.package.PackageConf (package), refpose.reproducible (reproducible: its AUTO), and the keyword defaults of refpose.synthetic.scene.synthesize (datasets.*.synthetic).
# They are here so that validation fills in every key (rules pass whole sections as params, whose changes
# Snakemake detects); tests/test_config.py checks that both name the same keys with the same defaults.
# Thread counts are no keys: each rule's `threads` (--set-threads, a profile) is what the code gets.
$schema: "https://json-schema.org/draft/2020-12/schema"  # the draft Snakemake validates with
title: refpose workflow configuration
type: object
additionalProperties: false
required: [dataset, datasets]
properties:
  dataset:
    type: string
    description: name of the dataset to build (a key of `datasets`; its files live in data/<name>/)
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
  reproducible:
    enum: [auto, true, false, "true", "false"]  # the strings: what `--config reproducible=true` passes
    default: auto
    description: "true: the same inputs give byte-identical outputs (COLMAP seeded and on one thread, Poisson on one thread: refpose.reproducible, docs/determinism.md); auto: true for the synthetic presets, false for a user's dataset"
  sfm:
    type: object
    description: structure from motion (pycolmap)
    additionalProperties: false
    default: {}
    properties:
      max_num_features: {type: integer, minimum: 256, default: 2048, description: SIFT features per image}
      exhaustive_max_images: {type: integer, minimum: 2, default: 150, description: match all pairs up to this many database images; retrieval pairs above}
      retrieval_num_images: {type: integer, minimum: 1, default: 30, description: "above exhaustive_max_images: images matched with each image (vocabulary tree trained on the dataset's descriptors; covisibility for a given base_model/)"}
      refine_intrinsics: {type: boolean, default: false, description: refine focal length and distortion of known cameras in bundle adjustment}
      align_max_error_m: {type: number, exclusiveMinimum: 0, default: 0.5, description: RANSAC threshold of the Sim3 onto scale_reference.txt}
      sequence_overlap: {type: integer, minimum: 1, default: 5, description: sequence frames matched with this many successors}
      remove_alignment_outliers: {type: boolean, default: true, description: "de-register database images whose camera centre is farther than align_max_error_m from scale_reference.txt after alignment"}
      keypoint_adjustment: {type: boolean, default: true, description: "a base model built from db_images.txt: move each 3D point's observations onto one reference patch (affine Gauss-Newton) before a final global bundle adjustment (refpose.sfm.keypoints, docs/sfm.md)"}
      final_ba_cauchy_px: {type: number, minimum: 0, default: 0.5, description: "Cauchy loss scale (pixels) of the final global bundle adjustment of a base model built from db_images.txt, run to convergence; 0: least squares when keypoint_adjustment, else no final adjustment"}
      extend_base_poses: {type: string, enum: [auto, fixed, adjusted], default: auto, description: "the extension's final bundle adjustment: fixed holds the base model's frames (the paper's extended base model, bit-identical database poses); adjusted frees them, then puts the model back onto the base model's camera centres by a similarity transform, so the published database poses gain from the extra photos and sequences; auto: adjusted for a base model built from db_images.txt, fixed for a given base_model/"}
  mvs:
    type: object
    description: dense reconstruction (depth maps, fusion, screened Poisson)
    additionalProperties: false
    default: {}
    properties:
      backend: {type: string, enum: [auto, cpu, colmap], default: auto, description: "auto: COLMAP's PatchMatch where pycolmap has CUDA, else the CPU plane sweep"}
      max_image_size: {type: integer, minimum: 64, default: 512, description: long side of the undistorted views used for stereo}
      num_sources: {type: integer, minimum: 1, default: 6, description: source views per reference view}
      near_sources: {type: integer, minimum: 0, default: 3, description: "how many of the source views are the nearest ones looking the same way (at least 0.3 m away, optical axes within 45°) instead of the best by covisibility: sparse points lie mostly on the far textured scene, so covisibility passes over the views that see a blank wall beside the camera"}
      source_coverage: {type: boolean, default: true, description: "choose the source views after the nearest ones for what each adds to the coverage of the view's sparse points (a point counts for its first two views), not by score alone: a score ranking picks views that all see the middle of the image, and the periphery, which one or two views see, gets no pair of sources"}
      coarse_planes: {type: integer, minimum: 8, default: 96, description: fronto-parallel planes of the coarse sweep (uniform in inverse depth)}
      coarse_scale: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5, description: resolution of the coarse sweeps as a fraction of the views'}
      plane_families: {type: boolean, default: true, description: "also sweep planes parallel to the scene's dominant directions (the ground, the main facade orientations), found in the sparse model"}
      family_planes: {type: integer, minimum: 8, default: 64, description: planes of each dominant-direction family (uniform in inverse plane distance)}
      min_plane_distance: {type: number, exclusiveMinimum: 0, default: 1.0, description: "metres; the nearest plane of a dominant-direction family (nearer surfaces are left to the fronto-parallel planes)"}
      fine_steps: {type: integer, minimum: 2, default: 8, description: fine hypotheses on each side of the coarse estimate}
      fine_span: {type: number, exclusiveMinimum: 0, default: 2.0, description: the fine hypotheses cover this many coarse plane steps on each side of the coarse estimate}
      cost: {type: string, enum: [ncc, census, both], default: ncc, description: matching cost}
      ncc_window: {type: integer, minimum: 3, default: 7}
      ncc_eps: {type: number, exclusiveMinimum: 0, default: 1.0e-6, description: "a window pair whose product of standard deviations (intensities 0..1) is below this is flat and has no NCC; 1e-6 is about 0.25 grey levels, so weakly textured walls still match"}
      census_radius: {type: integer, minimum: 1, maximum: 3, default: 3}
      best_k: {type: integer, minimum: 1, default: 2, description: sources that count at each pixel (the best ones)}
      single_source_penalty: {type: number, default: 0.05, description: "with best_k 2: where only one source view sees a pixel (at a depth hypothesis), that source's cost plus this counts, instead of its mean with a miss (cost 1), which no depth passes; negative: the mean with the miss"}
      p1: {type: number, minimum: 0, default: 0.1, description: "SGM penalty of a one-step change between neighbouring pixels (costs are in 0..1 for census, 0..2 for 1 - NCC)"}
      p2: {type: number, minimum: 0, default: 1.0, description: SGM penalty of a larger change}
      paths: {type: integer, enum: [4, 8], default: 4, description: "SGM aggregation paths: 4 (rows and columns) or 8 (also the diagonals)"}
      max_cost: {type: number, minimum: 0, default: 0.3, description: reject depths whose matching cost is higher}
      propagation: {type: boolean, default: true, description: "a second pass once every view has a depth map: each pixel also tries the depths its source views see there and the local planes of pixels propagation_offsets away, and keeps the one the images agree with best (PatchMatch-style propagation)"}
      propagation_passes: {type: integer, minimum: 1, default: 1, description: "passes of the propagation over all views, each from the previous pass's maps: a depth that reached a view in one pass can reach that view's sources in the next"}
      propagation_iterations: {type: integer, minimum: 0, default: 2, description: rounds of the in-image plane propagation}
      propagation_offsets: {type: array, items: {type: integer, minimum: 1}, minItems: 1, default: [4, 16, 64], description: "pixels; the distances (left, right, up, down) from which local planes are propagated"}
      propagation_max_cost: {type: number, minimum: 0, default: 0.45, description: a propagated depth is kept at or below this matching cost}
      min_consistent: {type: integer, minimum: 1, default: 1, description: views that must confirm a depth for fusion}
      neighbours: {type: integer, minimum: 1, default: 12, description: "views that may confirm a view's depths in fusion (best covisibility first; more than the stereo sources)"}
      max_rel_depth: {type: number, exclusiveMinimum: 0, default: 0.01, description: relative depth difference within which a view confirms a depth (COLMAP's default)}
      max_grazing_gain: {type: number, minimum: 1, default: 1.0, description: "fusion tolerances (max_rel_depth, max_reproj_px) grow by 1/cos of the incidence on the confirming view's surface, up to this factor (1: COLMAP's fixed tolerances)"}
      grazing_max_normal_deg: {type: number, minimum: 0, maximum: 180, default: 15.0, description: "the grazing gain applies only where the confirming view's surface normal (from its depth map) is within this angle of the point's"}
      free_space_margin: {type: number, minimum: 0, default: 0.02, description: "a view whose depth at a point's projection is this much (relative) behind the point sees through it (a free-space violation)"}
      max_violations_ratio: {type: number, minimum: 0, default: 1.0, description: "a fused point is dropped when more views than this times its confirming views see through it"}
      max_reproj_px: {type: number, exclusiveMinimum: 0, default: 2.0, description: "forward-backward reprojection error (pixels) within which a view confirms a depth (COLMAP's default)"}
      stride: {type: integer, minimum: 1, default: 1, description: fusion uses every stride-th pixel (row and column) of each depth map}
      voxel: {type: number, exclusiveMinimum: 0, default: 0.03, description: metres; resolution of the fused cloud}
      plane_fill: {type: boolean, default: false, description: "fill the holes of the scene's large planes (weakly textured walls, the street) with points on the plane where the views' confirmed depths allow a surface there (refpose.mvs.planes, docs/mvs.md)"}
      plane_min_points: {type: integer, minimum: 3, default: 5000, description: "fused points a plane of the fill needs (at 3 cm voxels about 5 m²)"}
      plane_distance_m: {type: number, exclusiveMinimum: 0, default: 0.04, description: "metres; a fused point this close to a plane (and its normal within plane_normal_deg) is on it"}
      plane_normal_deg: {type: number, minimum: 0, maximum: 90, default: 30.0, description: "a point's normal within this angle of a plane's is on it"}
      plane_close_m: {type: number, exclusiveMinimum: 0, default: 1.0, description: "metres; gaps up to twice this between a plane's points are inside its region (morphological closing)"}
      plane_tolerance: {type: number, exclusiveMinimum: 0, default: 0.03, description: "relative depth by which a fused point lies behind a fill point on a view's ray for that view to see through it"}
      plane_max_violations: {type: number, minimum: 0, maximum: 1, default: 0.1, description: "a fill point is dropped where more than this fraction of the views that see it see through it"}
      plane_min_views: {type: integer, minimum: 1, default: 2, description: "a fill point is dropped where fewer views than this see it"}
      plane_min_support: {type: integer, minimum: 0, default: 1, description: "a fill point is dropped where fewer views than this have a depth within plane_tolerance of it in their own depth maps (0: no such test)"}
      plane_max_facades: {type: integer, minimum: 0, default: 4, description: "horizontal plane orientations (facade normals) the fill looks for besides the up direction"}
      plane_max_texture: {type: number, minimum: 0, default: 0.0, description: "fill only where at least half of the views that see a candidate see a flat image there: the standard deviation of the grey levels (0..255) in a 7 x 7 window at most this (0: any texture)"}
      plane_max_colour_spread: {type: number, minimum: 0, default: 0.0, description: "fill only where the views that see a candidate agree on its colour: the robust standard deviation across them of the chromaticity (r, g)/(r+g+b) of the 7 x 7 mean colour there, x 255, at most this (0: no such test)"}
      poisson_depth: {type: integer, minimum: 6, maximum: 13, default: 11}
      density_quantile: {type: number, minimum: 0, maximum: 1, default: 0.02}
      trim_distance: {type: number, exclusiveMinimum: 0, default: 0.1, description: metres; mesh farther from every fused point is removed}
      outlier_neighbours: {type: integer, minimum: 0, default: 0, description: "before Poisson, fused points whose outlier_neighbours-th nearest other point is farther than outlier_radius_m are dropped (isolated depths; 0: off)"}
      outlier_radius_m: {type: number, exclusiveMinimum: 0, default: 0.12, description: metres; see outlier_neighbours}
      trim_to_all_points: {type: boolean, default: true, description: "trim_distance counts from every fused point, the isolated ones that outlier_neighbours drops included"}
      max_faces: {type: integer, minimum: 1000, default: 2000000}
      texture: {type: boolean, default: true, description: "bake a texture for the mesh from the best-facing day view of each face (rule mesh_texture, refpose.mvs.texture) and render it in the refinement; false: the vertex colours"}
      texel_m: {type: number, exclusiveMinimum: 0, default: 0.015, description: "metres: a texel's side on the surface (grows where the atlas would exceed texture_max_atlas_px)"}
      texture_max_square: {type: integer, minimum: 2, default: 48, description: a face's square of texels has at most this many on a side}
      texture_max_atlas_px: {type: integer, minimum: 64, maximum: 16384, default: 16384, description: "the atlas's largest side (OpenGL's texture size limit on Mesa)"}
      texture_visibility_stride: {type: integer, minimum: 1, default: 2, description: "one ray per stride x stride pixels of each view decides which view colours each face"}
      texture_occlusion_tolerance: {type: number, minimum: 0, default: 0.03, description: "relative depth behind a view's surface at which a texel counts as occluded in that view (it then takes the vertex colours)"}
      texture_pose_sigma_m: {type: number, minimum: 0, default: 0.005, description: "metres; each face takes the view with the most pixels of it times 1/(1 + (sigma/this)^2), sigma the first-order uncertainty of the view's camera centre from its own observations, so that poorly registered photos colour only what no better view sees (0: every view alike)"}
      texture_blend_views: {type: integer, minimum: 1, maximum: 8, default: 1, description: "a face's texels are the mean of its this many best views (by pixels times the weight above), each weighted by that score, over the views that see the texel unoccluded (1: the best view alone)"}
  refine:
    type: object
    description: per-query iterative refinement by view synthesis (render, match, lift, LO-RANSAC P3P, refine)
    additionalProperties: false
    default: {}
    properties:
      features: {type: string, enum: [xfeat, xfeat+lighterglue, disk+lightglue, aliked+lightglue, sift, d2net], default: xfeat, description: "feature configuration (refpose.features.CONFS)"}
      fallback_features: {type: [string, "null"], enum: [xfeat, xfeat+lighterglue, disk+lightglue, aliked+lightglue, sift, d2net, null], default: null, description: "a second feature configuration, tried only on a query that `features` fails (the record keeps both attempts)"}
      d2net_weights: {type: [string, "null"], default: null, description: "path of D2-Net's d2_tf.pth (only for features: d2net; D2-Net ships no weights on PyPI)"}
      renderer: {type: string, enum: [pyrender, raycast], default: pyrender, description: "pyrender: OpenGL through EGL; raycast: Open3D's Embree ray caster"}
      num_iterations: {type: integer, minimum: 1, default: 5}
      min_effective_inliers: {type: integer, minimum: 0, default: 10, description: a pose is accepted with more than this many effective inliers}
      cell_px: {type: integer, minimum: 1, default: 50, description: effective inliers count at most one inlier per cell of this size (pixels)}
      ransac_max_error_px: {type: number, exclusiveMinimum: 0, default: 6.0, description: LO-RANSAC inlier threshold (pixels)}
      min_matches: {type: integer, minimum: 4, default: 6, description: fewer lifted matches end the query as failed}
      max_depth_jump: {type: number, exclusiveMinimum: 0, default: 0.03, description: "rendered keypoints are lifted only where the 2x2 depth block varies less than this (relative): no points across depth edges"}
      stop_position_m: {type: number, minimum: 0, default: 0.002, description: stop early when an iteration moves the camera less than this ...}
      stop_rotation_deg: {type: number, minimum: 0, default: 0.02, description: "... and rotates it less than this"}
      select: {type: string, enum: [best, last, pooled], default: best, description: "the final pose: that of the iteration with the most effective inliers (best; a later one wins ties), of the last iteration (the paper), or solved from the pooled inliers of the iterations after the first, each real keypoint at the mean of its lifted points (pooled; docs/refine.md)"}
      refine_focal_length: {type: boolean, default: false}
      refine_extra_params: {type: boolean, default: false, description: refine the distortion parameters too}
      group_size: {type: integer, minimum: 1, maximum: 10000, default: 4, description: "queries a job of the per-query stages handles, in the order of queries_with_intrinsics.txt (1: one job per query, rule refine_query; more: rule refine_batch, whose one job loads the mesh and the networks once for its queries, then refine_query copies each query's outputs; so do the comparison refinement, the baselines, their review sheets and the DCRE points; a query appended to the list re-runs only the last batch; docs/scaling.md)"}
      tiles: {type: boolean, default: false, description: "render from the mesh's tiles (rule mesh_tiles, results/<ds>/mesh/tiles/): a job loads only those its query's view reaches (docs/scaling.md)"}
      tile_size_m: {type: number, exclusiveMinimum: 0, default: 20.0, description: "side of a tile's grid cell in the mesh's x and y (metres); a face belongs to the cell of its centroid"}
      tile_margin_m: {type: number, minimum: 0, default: 5.0, description: "tiles are loaded for the view from anywhere this close to the current pose; when the pose leaves them they are loaded anew"}
      tile_margin_deg: {type: number, minimum: 0, maximum: 45, default: 10.0, description: "... and with a field of view this much wider on every side"}
      tile_far_m: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "tiles farther than this are not loaded (null: the renderer's far plane, 400 m: the rendering equals the whole mesh's; a smaller distance drops what lies beyond it)"}
      tile_lod_voxel_m: {type: number, exclusiveMinimum: 0, default: 0.1, description: "rule mesh_tiles cuts each tile at coarser levels too, its vertices pooled on voxels of this size, then 2x, 4x, ... (docs/scaling.md)"}
      tile_lod_levels: {type: integer, minimum: 0, maximum: 8, default: 4, description: "how many coarser levels rule mesh_tiles cuts per tile (0: none; cut only with tile_lod_px set)"}
      tile_lod_px: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "a tile loads at the coarsest level whose voxel projects to at most this many pixels at the tile's nearest point (null: every tile at full detail, the rendering equals the whole mesh's)"}
      tile_occlusion: {type: boolean, default: true, description: "renderer pyrender: a tile of the view hidden behind the surface of the tiles loaded is not loaded (occlusion culling against the rendered depth; the rendering stays the whole mesh's, docs/scaling.md)"}
      views:
        type: array
        items: {type: string, enum: [mesh, invsfm]}
        minItems: 1
        uniqueItems: true
        default: [mesh]
        description: "the renderings each iteration matches the query against: mesh, invsfm (a network rendering the view from the reference model's SIFT points, trained by rule invsfm_train; settings in the invsfm section) or both, their 2D-3D matches concatenated before LO-RANSAC (the paper's Sect. 3.3; docs/invsfm.md)"
  invsfm:
    type: object
    description: "invSfM rendering (docs/invsfm.md): a CoarseNet-style U-Net trained on the database images (rule invsfm_train, run only when refine.views names invsfm) renders a view from the visible SfM points' depth and SIFT descriptors"
    additionalProperties: false
    default: {}
    properties:
      train_minutes: {type: number, exclusiveMinimum: 0, default: 10.0, description: "wall-clock budget of the training loop (minutes; measured on 2 shared CPU cores in docs/invsfm.md)"}
      max_steps: {type: [integer, "null"], minimum: 1, default: null, description: "also stop after this many optimizer steps (null: the time budget only; a fixed count makes the weights independent of the machine's speed)"}
      long_side: {type: integer, minimum: 32, default: 256, description: "the network's grid: the long image side in pixels, at training and at rendering (the rendering is upsampled to the query's size)"}
      base_channels: {type: integer, minimum: 1, default: 8, description: "channels of the U-Net's first level (doubled per level, at most 8x)"}
      levels: {type: integer, minimum: 2, maximum: 8, default: 5, description: U-Net levels}
      batch_size: {type: integer, minimum: 1, default: 8}
      train_crop_px: {type: integer, minimum: 0, default: 128, description: "training takes random crops of this size (pixels of the grid; 0: whole images)"}
      learning_rate: {type: number, exclusiveMinimum: 0, default: 0.002, description: Adam's learning rate}
      gradient_weight: {type: number, minimum: 0, default: 1.0, description: "loss = L1 + gradient_weight x L1 of the image gradients (no perceptual loss: it needs VGG weights)"}
      validation_fraction: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.1, description: "database images held out of the training (at least one)"}
      point_dropout: {type: number, minimum: 0, maximum: 1, default: 0.3, description: "training: each sample drops a random fraction (0 .. this) of its points"}
      depth_tolerance: {type: number, minimum: 0, default: 0.05, description: "a point is visible unless it lies more than this (relative) behind the mesh depth at its pixel (no VisibNet)"}
      lift_radius_px: {type: number, exclusiveMinimum: 0, default: 8.0, description: "a keypoint of the invSfM rendering is lifted with the depth of the nearest projected point within this radius (query image pixels)"}
      colour: {type: boolean, default: false, description: "the points' RGB (the model's colours) as 3 more input channels beside depth and SIFT, as invSfM allows"}
      seed: {type: integer, minimum: 0, default: 0, description: "the network's initialisation, the validation split, the batches and the dropout"}
  baselines:
    type: object
    description: "registration baselines (SIFT and learned features against the model); they accept a pose with the refine section's ransac_max_error_px, cell_px and min_effective_inliers"
    additionalProperties: false
    default: {}
    properties:
      num_covisible: {type: integer, minimum: 1, default: 20, description: "a query is matched against its day photo and the model images that share most 3D points with it (without a day photo in the model: those observing most model points in the view of its initial pose)"}
      learned_features: {type: [string, "null"], enum: [xfeat, xfeat+lighterglue, disk+lightglue, aliked+lightglue, sift, d2net, null], default: null, description: "feature configuration of the learned baseline (refpose.features.CONFS); null: the refinement's refine.features (the paper used D2-Net for both, so the comparison isolates what the rendering adds); d2net needs refine.d2net_weights"}
      triangulation_pairs: {type: integer, minimum: 1, default: 5, description: "re-triangulation with the learned features: each model image is matched with this many of its most covisible images"}
      max_epipolar_error_px: {type: number, exclusiveMinimum: 0, default: 4.0, description: "re-triangulation: a match farther than this from the epipolar line of the known relative pose is dropped"}
      sift_max_ratio: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.8, description: "Lowe's ratio of the SIFT baseline's mutual matching"}
  uncertainty:
    type: object
    description: "the uncertainty of every refined pose, from its final inliers (the paper's Sect. 4): sampling, first-order, Monte Carlo; poses are solved with the refine section's settings"
    additionalProperties: false
    default: {}
    properties:
      sampling_fractions:
        type: array
        items: {type: number, exclusiveMinimum: 0, maximum: 1}
        minItems: 1
        default: [0.1, 0.3, 0.5, 0.9]
        description: fractions of the inliers in each random subset
      draws: {type: integer, minimum: 1, maximum: 10000, default: 50, description: random subsets per fraction}
      first_order_samples: {type: integer, minimum: 10, maximum: 1000000, default: 1000, description: poses drawn from the first-order covariance}
      monte_carlo_runs: {type: integer, minimum: 1, maximum: 10000, default: 50, description: re-refinements with noise of the residuals' sigma added to the observations}
      seed: {type: integer, minimum: 0, default: 0, description: "with each query's name, the seed of its draws"}
      compare_features: {type: [string, "null"], enum: [xfeat, xfeat+lighterglue, disk+lightglue, aliked+lightglue, sift, d2net, null], default: aliked+lightglue, description: "each query is refined once more with this feature configuration (rule refine_compare, results/<ds>/compare/); the difference to the reference pose is the estimate compare_features (the paper's Compare-Mesh idea, across features); null: not run. Must differ from refine.features"}
      reported: {type: string, pattern: "^(sampling_[0-9.]+|first_order|monte_carlo|prev_iter|compare_features)/(median|p90)$", default: "sampling_0.1/median", description: "the estimate reported as each query's uncertainty: <estimator>[_<fraction>]/<statistic> (gt/uncertainty.json names the one that bounds the true error on synthtown)"}
      reported_multiple: {type: number, exclusiveMinimum: 0, maximum: 100, default: 1.0, description: the reported uncertainty is the estimate times this}
  sensitivity:
    type: object
    description: "the sensitivity of the refinement to the initial pose (the paper's Fig. 14): target `snakemake sensitivity`, not in the default target"
    additionalProperties: false
    default: {}
    properties:
      rotations_deg: {type: array, items: {type: number, minimum: 0, maximum: 180}, minItems: 1, default: [0, 5, 10, 20, 30], description: rotation errors of the starts (degrees)}
      positions_m: {type: array, items: {type: number, minimum: 0}, minItems: 1, default: [0, 1, 2.5, 5, 10], description: camera-centre errors of the starts (metres)}
      trials: {type: integer, minimum: 1, maximum: 1000, default: 10, description: random directions per cell (the paper used 50); a cell without error has one start}
      queries: {type: integer, minimum: 1, default: 4, description: queries the grid is run on, chosen by seed}
      seed: {type: integer, minimum: 0, default: 0, description: "the choice of the queries, and with each query and cell the directions of its starts"}
      success_position_m: {type: number, exclusiveMinimum: 0, default: 0.25, description: a start succeeds when it ends closer than this to the reference pose ...}
      success_rotation_deg: {type: number, exclusiveMinimum: 0, default: 1.0, description: ... and within this rotation}
      stop_position_m: {type: [number, "null"], exclusiveMinimum: 0, default: 0.05, description: "a start's refinement stops once an iteration moves the camera less than this ... (null: refine.stop_position_m, as rule refine_query)"}
      stop_rotation_deg: {type: [number, "null"], exclusiveMinimum: 0, default: 0.2, description: "... and turns it less than this (null: refine.stop_rotation_deg)"}
      cells_per_job: {type: integer, minimum: 1, default: 25, description: "cells of one query per job: 1, one job per cell (rule sensitivity_cell), which a cluster spreads (profiles/slurm); more, as the default 25 (a job per query on one machine), rule sensitivity_batch runs them with the mesh, the networks and the query's features loaded once (the records are the same)"}
  evaluate:
    type: object
    description: "scoring localization results against the reference poses (docs/evaluate.md): rule evaluate, the DCRE points, the Table-1 twin"
    additionalProperties: false
    default: {}
    properties:
      submissions:
        type: object
        additionalProperties: {type: string}
        propertyNames: {pattern: "^[A-Za-z0-9][A-Za-z0-9_.+ -]*$"}
        default: {}
        description: "name -> submission file (visuallocalization.net format: name qw qx qy qz tx ty tz, cam_from_world; full names or basenames), relative to the working directory: rule evaluate scores each against the dataset's refined poses (results/<ds>/evaluation/submissions/); empty: no evaluate job"
      dcre_stride: {type: integer, minimum: 1, maximum: 64, default: 8, description: "DCRE points: every dcre_stride-th pixel in x and y of the rendering at the reference pose (1: every pixel; docs/evaluate.md has the measured difference)"}
      renderer: {type: string, enum: [pyrender, raycast], default: pyrender, description: the renderer of the DCRE depth}
      twin_noise_m:
        type: array
        items: {type: number, minimum: 0}
        default: [0.05, 0.15, 0.5]
        description: "the Table-1 twin's noisy truths: sigma (m) of the Gaussian noise on each axis of the camera centre, one per level (pairs with twin_noise_deg)"
      twin_noise_deg:
        type: array
        items: {type: number, minimum: 0}
        default: [0.25, 0.75, 2.5]
        description: "sigma (deg) of the Gaussian rotation vector noise of each level (pairs with twin_noise_m)"
      seed: {type: integer, minimum: 0, default: 0, description: the seed of the twin's noise}
  package:
    type: object
    description: "the packaged dataset, results/<ds>/dataset/ (refpose.package; README: The packaged dataset)"
    additionalProperties: false
    default: {}
    properties:
      version: {type: string, minLength: 1, default: "1.0", description: "the dataset's version, in manifest.json"}
      previous: {type: [string, "null"], default: null, description: "a previous release's packaged folder (a results/<ds>/dataset/ kept from an earlier run, relative to the workflow's folder or absolute): pose_differences then compares each pose with it, and manifest.json names its version as the one this release diffs against"}
      text_model: {type: boolean, default: false, description: "also write the public reference model as COLMAP text (public/model_text/)"}
      kapture_points: {type: boolean, default: true, description: "the kapture export also carries the reference model's keypoints and 3D points (not only sensors, records and trajectories)"}
  initial:
    type: object
    description: initial poses of the night queries
    additionalProperties: false
    default: {}
    properties:
      prefer:
        type: string
        enum: [given, day_photo]
        default: given
        description: "the source used when a query has both a pose in initial_poses.txt and a registered day photo in day_night_pairs.txt"
  datasets:
    type: object
    description: the datasets this workflow knows, by name
    minProperties: 1
    propertyNames:
      pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        allow_symlinks:
          type: boolean
          default: false
          description: "follow image paths that are symbolic links resolving outside data/<name>/ (refused by default: refpose.dataset.check_image_links, when the DAG is built)"
        synthetic:
          type: object
          description: generate data/<name>/ with the synthetic town generator
          additionalProperties: false
          properties:
            preset:
              type: string
              enum: [default, tiny]
              default: default
            seed:
              type: integer
              minimum: 0
              default: 0
            save_depth:
              type: boolean
              default: false
            overrides:
              type: object
              description: fields of the preset's TownSpec / ShotSpec to change (e.g. n_db, night_size)
