"""prs_jax.priors"""
