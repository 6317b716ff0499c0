"""prs_jax.metrics"""
