"""prs_jax.nn"""
