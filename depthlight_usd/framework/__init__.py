"""The stage framework: what a stage is (its spec) and what it gets when it runs (its context)."""
