"""Quasi-static physics digital twin of the TDCR: rod statics, tendon friction, sensor models."""
