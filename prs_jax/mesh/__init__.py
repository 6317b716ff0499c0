"""prs_jax.mesh"""
