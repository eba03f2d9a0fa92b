# Open Job Description job template: one vdbflow shot, in three steps.
#   export  -- the motion cache, in chunks of frames (tasks run in any order, at once: they merge)
#   advect  -- the key frame's strokes carried through the cache (one task, or a Dask cluster)
#   render  -- the frames, in chunks (merging into one strokes.usda and preview)
# Validated by tests/test_docs.py with openjd-model. Submit with e.g.
#   openjd run docs/farm/vdbflow-shot.openjd.yaml --job-param Scene=/shots/sh010/anim.usd ...
specificationVersion: jobtemplate-2023-09
extensions:
  - TASK_CHUNKING
name: "vdbflow {{Param.ShotName}}"
parameterDefinitions:
  - name: ShotName
    type: STRING
    default: sh010
  - name: Scene
    type: PATH
    objectType: FILE
    dataFlow: IN
    description: The animated USD stage (a shared path every worker can read).
  - name: KeyFrame
    type: PATH
    objectType: FILE
    dataFlow: IN
    description: The key-frame drawing (.svg).
  - name: Camera
    type: STRING
    default: /camera
  - name: OutDir
    type: PATH
    objectType: DIRECTORY
    dataFlow: OUT
    description: The shot's folder on the shared filesystem.
  - name: Frames
    type: STRING
    default: "1-144"
    description: The frames, as a farm frame spec.
  - name: KeyFrameNumber
    type: INT
    default: 1
  - name: VoxelSize
    type: FLOAT
    default: 0.5
  - name: ChunkSize
    type: INT
    default: 12
    minValue: 1
steps:
  - name: export
    parameterSpace:
      taskParameterDefinitions:
        - name: Chunk
          type: CHUNK[INT]
          range: "{{Param.Frames}}"
          chunks:
            defaultTaskCount: "{{Param.ChunkSize}}"
            rangeConstraint: CONTIGUOUS
    script:
      actions:
        onRun:
          command: vdbflow
          args:
            - export
            - "{{Param.Scene}}"
            - --out
            - "{{Param.OutDir}}/cache"
            - --voxel-size
            - "{{Param.VoxelSize}}"
            - --frames
            - "{{Task.Param.Chunk}}"
            - --progress
            - openjd
  - name: advect
    dependencies:
      - dependsOn: export
    script:
      actions:
        onRun:
          command: vdbflow
          args:
            - advect
            - "{{Param.OutDir}}/cache"
            - --keyframe
            - "{{Param.KeyFrame}}"
            - --stage
            - "{{Param.Scene}}"
            - --camera
            - "{{Param.Camera}}"
            - --key-frame
            - "{{Param.KeyFrameNumber}}"
            - --window
            - "on"
            - --out
            - "{{Param.OutDir}}/result.npz"
            - --progress
            - openjd
  - name: render
    dependencies:
      - dependsOn: advect
    parameterSpace:
      taskParameterDefinitions:
        - name: Chunk
          type: CHUNK[INT]
          range: "{{Param.Frames}}"
          chunks:
            defaultTaskCount: "{{Param.ChunkSize}}"
            rangeConstraint: CONTIGUOUS
    script:
      actions:
        onRun:
          command: vdbflow
          args:
            - render
            - "{{Param.OutDir}}/result.npz"
            - --out
            - "{{Param.OutDir}}/frames"
            - --occlude
            - --frames
            - "{{Task.Param.Chunk}}"
            - --progress
            - openjd
