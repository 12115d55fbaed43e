"""Ensemble mining (thesis genetic search): written against ``mocaplabel.mining`` once it lands."""
