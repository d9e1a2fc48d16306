"""The estimator: calibration, starts, batch and recursive least squares, uncertainty.

A library that imports numpy and scipy only (never asyncio), usable on recorded data.
"""
