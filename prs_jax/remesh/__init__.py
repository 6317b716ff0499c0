"""prs_jax.remesh"""
