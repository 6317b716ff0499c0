"""prs_jax: learned sharp-feature priors for resolution-free surface remeshing, in JAX."""

__version__ = "0.1.0"
