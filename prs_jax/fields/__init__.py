"""prs_jax.fields"""
