"""The environments: the vector env (the engine), the PettingZoo and Gymnasium views, TorchRL."""
