$schema: https://json-schema.org/draft/2020-12/schema
title: Simulation and demonstration settings
description: >
  Schema fragment for the `sim` and `demos` sections of a scale file; reference them as
  sim.schema.yaml#/$defs/sim and sim.schema.yaml#/$defs/demos. Defaults are the `default` scale
  (docs/simulation.md explains the choices; the paper scale caps every task at 1800, the default scale the source tasks).
$defs:
  sim:
    description: The simulated tasks (alter.envs.make arguments).
    type: object
    additionalProperties: false
    default: {}
    properties:
      robot:
        description: Arm model in both robot slots (Kinova3 is the authors' simulation arm and the measured default).
        enum: [Kinova3, XArm7]
        default: Kinova3
      control_freq:
        description: Control steps per simulated second (the authors used 10-20 Hz); 2 ms physics steps.
        type: integer
        enum: [10, 20]
        default: 20
      image_size:
        description: Side of the square shoulder-camera images in pixels (rendered when obs has rgb).
        type: integer
        minimum: 16
        maximum: 512
        default: 84
      obs:
        description: Which per-agent observations environments produce and demos record (state is always there).
        type: array
        items: {enum: [state, rgb]}
        contains: {const: state}
        uniqueItems: true
        default: [state]
      fast_render:
        description: Rendering fast path (no multisampling, reflections, shadows or pedestal meshes).
        type: boolean
        default: true
      max_steps:
        description: Episode cap in env steps per task (the paper's cap is 1800; scripted experts need ~140 / ~215 / ~225).
        type: object
        additionalProperties: false
        default: {}
        properties:
          place_return: {type: integer, minimum: 1, maximum: 1800, default: 1800}
          wipe_return: {type: integer, minimum: 1, maximum: 1800, default: 1800}
          place_wipe: {type: integer, minimum: 1, maximum: 1800, default: 1200}
  demos:
    description: Scripted expert demonstrations (alter demos); successful episodes only.
    type: object
    additionalProperties: false
    default: {}
    properties:
      source_episodes:
        description: Single-arm expert episodes per source task (the base policy's training data).
        type: object
        additionalProperties: false
        default: {}
        properties:
          place_return: {type: integer, minimum: 1, default: 60}
          wipe_return: {type: integer, minimum: 1, default: 60}
      collab_episodes:
        description: Two-arm episodes collected once; the adaptation budgets are its nested prefixes (largest budget).
        type: integer
        minimum: 1
        default: 60
      action_noise:
        description: "DART-style noise in the source-task demos (the base's data): std (action units) added to the executed pose actions of the expert; the recorded actions stay the expert's, so the demos show recoveries (0 = none). The two-arm demos stay noise-free."
        type: number
        minimum: 0
        maximum: 1
        default: 0.0
      noise_correlation:
        description: AR(1) coefficient of the action noise over time (0 = white; near 1 = slow drift, like a policy's bias).
        type: number
        minimum: 0
        exclusiveMaximum: 1
        default: 0.0
      gripper_noise:
        description: "Per-step probability, while the source expert holds the gripper open, of a false close of 2-6 executed steps (recorded actions stay open), so the demos show re-opening (0 = none)."
        type: number
        minimum: 0
        maximum: 1
        default: 0.0
      precise_noise:
        description: "Factor on the source demos' pose noise while the expert lowers and releases the tray or sponge at its goal (the last centimetres, where the task's 1.5 cm tolerance is decided); 1 = the same noise everywhere (docs/simulation.md)."
        type: number
        minimum: 0
        maximum: 1
        default: 1.0
      collab_pace:
        description: "Two-arm demos: [LO, HI] speed factor of one arm's approach per demo (even demos the sponge arm, odd the tray arm), drawn uniformly, so that the demos show robot 0 holding a parked tray over dirty tiles and robot 1 waiting with the sponge ready (alter demos --pace; null = both arms at the scripted pace)."
        type: ["array", "null"]
        items: {type: number, exclusiveMinimum: 0, maximum: 1}
        minItems: 2
        maxItems: 2
        default: null
      seed:
        description: Base seed of the demos; episode k's seed derives from it and k only.
        type: integer
        minimum: 0
        default: 0
