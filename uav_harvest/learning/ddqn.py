"""Double DQN learner (paper §V): one Q-network shared by all UAVs, a soft-updated target network.

Equations of the paper: the DDQN target (paper §V-B, Eq. (43)), the loss (paper §V-B, Eq. (42)), the target
update (paper §V-B, Eq. (41)), the exploration policy (paper §V-D, Eq. (45)) and evaluation (paper §V-D, Eq. (44)).
The large-margin loss on demonstrated transitions is DQfD's (Hester et al. 2018, eq. 2), not the paper's.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from uav_harvest.learning.config import LearningConfig
from uav_harvest.learning.observation import ObservationEncoder
from uav_harvest.learning.replay import ReplaySample
from uav_harvest.sim.types import NUM_ACTIONS

Inputs = tuple[torch.Tensor, ...]


@dataclass
class TrainingBatch:
    """A minibatch as network inputs: o, a, r, o', terminal (1.0 where o' is terminal)."""

    observation: Inputs
    action: torch.Tensor  # int64 [B]
    reward: torch.Tensor  # float32 [B]
    next_observation: Inputs
    terminal: torch.Tensor  # float32 [B]
    # float32 [B]: gamma^k of each row's bootstrap, k = rewards summed in ``reward`` (n-step returns)
    bootstrap_discount: torch.Tensor | None = None
    # float32 [B]: margin-loss weight, > 0 exactly where a is a demonstrated action (1.0 unless balanced)
    demonstration: torch.Tensor | None = None
    # bool [B, 6]: the demonstrated action and those shown as equally good (None: a alone)
    expert_actions: torch.Tensor | None = None
    # bool [B, 6]: greedy's labels of the agent's own rows (DAgger-style; all False where a row has none),
    # and the weight of their margin loss (LearningConfig.greedy_labels; not in the paper)
    guide_actions: torch.Tensor | None = None
    guide_weight: float = 0.0

    @classmethod
    def from_sample(cls, sample: ReplaySample, builder: ObservationEncoder,
                    device: str | torch.device | None = None, demonstrations: int = 0,
                    action_weights: np.ndarray | None = None, discount: float = 1.0) -> TrainingBatch:
        """The network inputs of ``sample``; its last ``demonstrations`` rows are demonstrations, their
        margin-loss weight ``action_weights[a]`` (per action; 1.0 when omitted); rows of k > 1 steps
        bootstrap with ``discount``^k."""
        observation, next_observation = sample.observations(builder)
        demonstration = expert_actions = None
        if demonstrations:
            weight = np.zeros(len(sample), dtype=np.float32)
            shown = slice(len(sample) - demonstrations, len(sample))
            weight[shown] = 1.0 if action_weights is None else action_weights[sample.action[shown]]
            demonstration = torch.as_tensor(weight, device=device)
            bits = (sample.equal_action_mask()[:, None] >> np.arange(NUM_ACTIONS, dtype=np.uint8)) & 1
            expert_actions = torch.as_tensor(bits.astype(bool), device=device)
        return cls(
            observation=observation.to_torch(device),
            action=torch.as_tensor(sample.action, dtype=torch.int64, device=device),
            reward=torch.as_tensor(sample.reward, dtype=torch.float32, device=device),
            next_observation=next_observation.to_torch(device),
            terminal=torch.as_tensor(sample.terminal, dtype=torch.float32, device=device),
            demonstration=demonstration,
            expert_actions=expert_actions,
            bootstrap_discount=None if sample.steps is None or (sample.steps == 1).all() else
            torch.as_tensor(float(discount) ** sample.steps, dtype=torch.float32, device=device),
        )


def adam_optimizer(parameters, config: LearningConfig, fused: bool = True) -> torch.optim.Adam:
    """Adam with the config's learning rate and AMSGrad. ``fused``: torch's single-kernel Adam (CPU and
    CUDA), the same update as the per-tensor loop but several times faster on CPU (``bench train``)."""
    return torch.optim.Adam(parameters, lr=config.learning_rate, amsgrad=config.amsgrad, fused=fused or None)


class DDQNAgent:
    """Online network Q_theta, target network Q_theta_bar and their Adam optimizer."""

    def __init__(self, network: nn.Module, config: LearningConfig, device: str | torch.device = "cpu") -> None:
        self.config = config
        self.device = torch.device(device)
        self.online = network.to(self.device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)  # theta_bar starts as theta
        self.optimizer = adam_optimizer(self.online.parameters(), config)
        self.updates = 0

    # --- acting -------------------------------------------------------------------------------

    def q_values(self, observation) -> torch.Tensor:
        """Q-values of an encoder's observation (anything with ``to_torch``) or of ready network inputs."""
        inputs = observation.to_torch(self.device) if hasattr(observation, "to_torch") else observation
        with torch.inference_mode():
            return self.online(*inputs)

    def act(self, observation, greedy: bool, rng: np.random.Generator) -> np.ndarray:
        """One action per agent: argmax Q (paper §V-D, Eq. (44)) or a draw from softmax(Q / beta) (Eq. (45))."""
        q = self.q_values(observation)
        if greedy:
            return q.argmax(dim=1).cpu().numpy()
        probabilities = softmax_policy(q, self.config.softmax_temperature).cpu().numpy()
        return sample_categorical(probabilities, rng)

    # --- learning -----------------------------------------------------------------------------

    def td_target(self, batch: TrainingBatch) -> torch.Tensor:
        """Y = r + gamma * Q_theta_bar(s', argmax_a' Q_theta(s', a')), no bootstrap at terminal s'
        (paper §V-B, Eq. (43)); gamma^k for a k-step row (r then sums k discounted rewards; not in the paper)."""
        with torch.no_grad():
            next_q_target = self.target(*batch.next_observation)
            if self.config.double_dqn:
                next_action = self.online(*batch.next_observation).argmax(dim=1)  # theta picks a'
            else:
                next_action = next_q_target.argmax(dim=1)  # DQN: max over theta_bar
            next_value = next_q_target.gather(1, next_action[:, None]).squeeze(1)  # theta_bar rates it
            discount = self.config.discount if batch.bootstrap_discount is None else batch.bootstrap_discount
            return batch.reward + discount * (1.0 - batch.terminal) * next_value

    def loss(self, batch: TrainingBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """L(theta) = mean (Q_theta(s, a) - Y)^2 over the minibatch (paper §V-B, Eq. (42)), plus lambda * J_E on the
        demonstrated rows; returns the total loss, Q_theta(s, a) and J_E (None without demonstrations)."""
        target = self.td_target(batch)
        q_all = self.online(*batch.observation)
        q_taken = q_all.gather(1, batch.action[:, None]).squeeze(1)
        if self.config.loss == "huber":
            loss = F.smooth_l1_loss(q_taken, target)
        else:
            loss = F.mse_loss(q_taken, target)
        margin_loss = None
        if batch.guide_actions is not None and batch.guide_weight > 0 and bool(batch.guide_actions.any()):
            # The same large margin towards greedy's set on the agent's own rows (DAgger-style labels).
            labelled = batch.guide_actions.any(dim=1)
            guide = large_margin_violation(q_all[labelled], batch.guide_actions[labelled],
                                           self.config.demonstrations.margin)
            loss = loss + batch.guide_weight * guide.mean()
        if batch.demonstration is not None:
            # J_E = max_a [Q(s, a) + l(a)] - max_{a in E} Q(s, a), l = margin except 0 on E (DQfD eq. 2,
            # where E = {a_E}; E also holds the moves shown as equally good, when the config keeps them).
            expert = batch.expert_actions
            if expert is None:
                expert = F.one_hot(batch.action, q_all.shape[1]).bool()
            violation = large_margin_violation(q_all, expert, self.config.demonstrations.margin)
            margin_loss = (violation * batch.demonstration).sum() / batch.demonstration.sum().clamp(min=1.0)
            loss = loss + self.config.demonstrations.margin_weight * margin_loss
        return loss, q_taken, margin_loss

    def update(self, batch: TrainingBatch) -> dict[str, float]:
        """One gradient step on ``batch``, then the soft target update; loss and mean Q before the step."""
        loss, q_taken, margin_loss = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.soft_update_target()
        self.updates += 1
        report = {"loss": float(loss.detach()), "q_mean": float(q_taken.detach().mean())}
        if margin_loss is not None:
            report["margin_loss"] = float(margin_loss.detach())
        return report

    def soft_update_target(self) -> None:
        """theta_bar <- (1 - tau) theta_bar + tau theta (paper §V-B, Eq. (41))."""
        with torch.no_grad():
            target: list[torch.Tensor] = [p for p in self.target.parameters()]
            online: list[torch.Tensor] = [p for p in self.online.parameters()]
            torch._foreach_lerp_(target, online, self.config.target_update_tau)

    # --- checkpoints --------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        # The moments come from the file; the implementation stays this agent's (older checkpoints saved
        # the per-tensor loop's settings).
        implementation = [{key: group[key] for key in ("fused", "foreach")} for group in self.optimizer.param_groups]
        self.optimizer.load_state_dict(state["optimizer"])
        for group, kept in zip(self.optimizer.param_groups, implementation):
            group.update(kept)
        self.updates = int(state["updates"])

    def set_learning_rate(self, learning_rate: float) -> None:
        """Adam's step size from the next update on (a resumed run lowering its rate); moments are kept."""
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate


def large_margin_violation(q: torch.Tensor, expert: torch.Tensor, margin: float) -> torch.Tensor:
    """Per row, max_a [Q(s, a) + l(a)] - max_{a in E} Q(s, a) with l = ``margin`` outside the set E
    (bool [B, 6]) and 0 on it (DQfD eq. 2 with a set of expert actions)."""
    margins = margin * (~expert).to(q.dtype)
    return (q + margins).max(dim=1).values - q.masked_fill(~expert, float("-inf")).max(dim=1).values


def softmax_policy(q: torch.Tensor, temperature: float) -> torch.Tensor:
    """pi(a | s) = exp(Q(s, a) / beta) / sum_a' exp(Q(s, a') / beta) (paper §V-D, Eq. (45)), in float64."""
    return torch.softmax(q.double() / temperature, dim=1)


def sample_categorical(probabilities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of ``probabilities`` [A, n] by inverse CDF with ``rng`` (reproducible)."""
    cumulative = np.cumsum(probabilities, axis=1)
    draws = rng.random(len(probabilities))[:, None] * cumulative[:, -1:]
    return np.minimum((cumulative <= draws).sum(axis=1), probabilities.shape[1] - 1)
