"""Synthetic data: MuJoCo scenes and motion, randomisation, and the gen_data job that renders and writes them."""
