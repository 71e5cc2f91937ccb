"""The shipped experiment configs, one file per experiment; installed as ``delightmono_jax.configs`` so that
``--config NAME`` finds them outside a checkout too (``delightmono configs`` lists them)."""
