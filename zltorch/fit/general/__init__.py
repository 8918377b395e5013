"""The controller search over a distribution of layouts (issue 22): training layouts from the
generator, the multi-layout arena of a search block, and the per-layout scores."""
