$schema: "http://json-schema.org/draft-07/schema#"
title: refpose workflow configuration
type: object
additionalProperties: false
required: [dataset, datasets]
properties:
  dataset:
    type: string
    description: name of the dataset to build (a key of `datasets`; its files live in data/<name>/)
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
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
      num_threads: {type: integer, minimum: 1, default: 2}
      sequence_overlap: {type: integer, minimum: 1, default: 5, description: sequence frames matched with this many successors}
      remove_alignment_outliers: {type: boolean, default: true, description: "de-register database images whose camera centre is farther than align_max_error_m from scale_reference.txt after alignment"}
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
              default: {}
