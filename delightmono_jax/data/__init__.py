"""Datasets (synthetic endoscope, SCARED, Hamlyn, a user's frames or video) and grain input pipelines."""
from delightmono_jax.data.datasets import build_dataset
from delightmono_jax.data.sequence import FrameSequenceDataset

__all__ = ["build_dataset", "FrameSequenceDataset"]
