"""ANN: the supervised baseline — regress the configuration that generated each target."""

from __future__ import annotations

from .network import NetworkSampler

__all__ = ["SupervisedANN"]


class SupervisedANN(NetworkSampler):
    """Same network as RobKiNet, trained on labelled (target, configuration) pairs with MSE in
    configuration space (a full-turn joint compared as (cos, sin), so it has no seam; a bounded
    one scaled to [−1, 1] by its limits). Where a target has two solutions (both elbows), the
    labels hold both and the regression averages them: the failure the paper describes."""

    name = "ann"
    label = "ANN"

    def training_data(self, seed: int):
        targets, configs = self.scenario.sample_labelled(self.config.n_train, seed=seed)
        return {"targets": targets, "configs": configs}

    def pair_errors(self, configs, batch):
        embed = self.net.head.embed
        return ((embed(configs) - embed(batch["configs"])) ** 2).sum(-1)
