"""Networks of the diffusion policy: EDM (edm.py), observation encoders (encoders.py), the DiT trunk
(dit.py), and the per-scale model/train/eval settings (config.py)."""
