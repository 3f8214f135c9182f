"""Learned and model-based static models of the TDCR: GAANet, MLP, PRBM (paper Sec. IV-V)."""
