"""Episode data: the HDF5 episode store (store.py) and the policy's training samples (sampler.py).

`alter.data.store` writes and reads episode files in the robomimic layout (docs/data-format.md):
EpisodeWriter (incremental, atomic), list_demos, read_demo, read_meta, validate.
"""
