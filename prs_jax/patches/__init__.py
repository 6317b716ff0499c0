"""prs_jax.patches"""
