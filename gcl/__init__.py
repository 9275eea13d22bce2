"""gcl: Grounded Curriculum Learning (Wang, Xu, Stone, Xiao) on TorchRL.

The curriculum method is environment-agnostic: task VAE, teacher, antagonist,
regret, grounding, curriculum samplers and TorchRL transforms, the training
loop, evaluation and the ``gcl`` command line.
"""

__version__ = "0.1.0"
