"""prs_jax.baselines"""
