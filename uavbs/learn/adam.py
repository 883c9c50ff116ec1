"""Adam for the value fit: torch's fused CPU kernel, called directly.

`torch.optim.Adam(fused=True)` runs the same kernel, but building it imports torch._dynamo
(~1 s of every learner's start), and each of its steps wraps the kernel in ~75 µs of Python.
This class calls `torch._fused_adam_` as that optimiser does, so its numbers equal it bit for
bit, and its `state_dict` has that optimiser's layout (a checkpoint of either loads into the
other).
"""

from __future__ import annotations

from typing import Any

import torch


class FusedAdam:
    """Adam without weight decay or amsgrad (Kingma & Ba, 2015), per parameter θ with gradient g:
        m ← β₁m + (1 − β₁)g,   v ← β₂v + (1 − β₂)g²,   t ← t + 1,
        θ ← θ − lr·(m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε).
    The moments start at zero; `step` reads each parameter's `.grad`."""

    def __init__(
        self,
        params: list[torch.nn.Parameter],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ):
        self.params = list(params)
        self.lr, self.betas, self.eps = float(lr), (float(betas[0]), float(betas[1])), float(eps)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.steps = [torch.tensor(0.0) for _ in self.params]  # float32, as torch keeps them

    def step(self) -> None:
        with torch.no_grad():
            torch._foreach_add_(self.steps, 1)
            torch._fused_adam_(
                self.params,
                [p.grad for p in self.params],
                self.exp_avg,
                self.exp_avg_sq,
                [],
                self.steps,
                amsgrad=False,
                lr=self.lr,
                beta1=self.betas[0],
                beta2=self.betas[1],
                weight_decay=0.0,
                eps=self.eps,
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )

    def state_dict(self) -> dict[str, Any]:
        """`torch.optim.Adam(fused=True).state_dict()`'s layout; parameters not stepped yet have
        no state, as there."""
        state = {
            i: {"step": t.clone(), "exp_avg": m.clone(), "exp_avg_sq": v.clone()}
            for i, (t, m, v) in enumerate(
                zip(self.steps, self.exp_avg, self.exp_avg_sq, strict=True)
            )
            if t.item() > 0
        }
        group = {
            "lr": self.lr,
            "betas": self.betas,
            "eps": self.eps,
            "weight_decay": 0,
            "amsgrad": False,
            "maximize": False,
            "foreach": None,
            "capturable": False,
            "differentiable": False,
            "fused": True,
            "decoupled_weight_decay": False,
            "params": list(range(len(self.params))),
        }
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, sd: dict[str, Any]) -> None:
        """Loads this class's or `torch.optim.Adam`'s state: one group, this many parameters of
        these shapes, no weight decay or amsgrad; anything else is refused."""
        groups = sd.get("param_groups", [])
        if len(groups) != 1 or len(groups[0].get("params", [])) != len(self.params):
            raise ValueError(
                f"optimiser state: expected 1 group of {len(self.params)} parameters, "
                f"got {[len(g.get('params', [])) for g in groups]}"
            )
        group = groups[0]
        if group.get("weight_decay", 0) or group.get("amsgrad", False):
            raise ValueError("optimiser state: weight decay or amsgrad, which this Adam has not")
        state = sd.get("state", {})
        for i, p in enumerate(self.params):
            s = state.get(i)
            if s is None:  # never stepped: the fresh state, as in __init__
                zero = torch.zeros_like(p)
                s = {"step": torch.tensor(0.0), "exp_avg": zero, "exp_avg_sq": zero}
            if s["exp_avg"].shape != p.shape or s["exp_avg_sq"].shape != p.shape:
                raise ValueError(
                    f"optimiser state: parameter {i} has moments of shape "
                    f"{tuple(s['exp_avg'].shape)}, the net {tuple(p.shape)}"
                )
            self.steps[i] = s["step"].detach().to(torch.float32).clone().reshape(())
            self.exp_avg[i] = s["exp_avg"].detach().to(p.dtype).clone()
            self.exp_avg_sq[i] = s["exp_avg_sq"].detach().to(p.dtype).clone()
        self.lr = float(group["lr"])
        self.betas = (float(group["betas"][0]), float(group["betas"][1]))
        self.eps = float(group["eps"])
