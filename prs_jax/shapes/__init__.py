"""prs_jax.shapes"""
