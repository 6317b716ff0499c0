"""prs_jax.coarse"""
