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
