import math

import pytest
import torch

from itdnet_training.losses import (
    freeze,
    multi_similarity_loss,
    reconstruction_loss,
    task_loss,
    task_weight,
    triplet_loss,
)


def test_triplet_takes_each_views_farthest_positive_and_nearest_negative():
    d = torch.tensor([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0], [0.0, 1.2], [0.0, 3.0]], requires_grad=True)
    positive = torch.zeros(5, 5, dtype=torch.bool)
    positive[0, 1] = positive[0, 2] = True
    negative = torch.zeros(5, 5, dtype=torch.bool)
    negative[0, 3] = negative[0, 4] = True
    loss = triplet_loss(d, positive, negative, margin=0.5)
    # Only view 0 has both: [3 - 1.2 + 0.5]_+ = 2.3.
    assert loss.item() == pytest.approx(2.3)
    loss.backward()
    assert d.grad[2].abs().sum() == 0 and d.grad[4].abs().sum() == 0  # neither the hardest
    # A batch where no view has both teaches nothing, and the step still runs.
    idle = triplet_loss(d, positive, torch.zeros_like(negative))
    assert idle.item() == 0.0 and idle.requires_grad


def test_multi_similarity_weighs_confusable_pairs_and_ignores_easy_ones():
    raw = torch.tensor([[1.0, 0.0], [0.8, 0.6], [0.0, 1.0], [0.9, 0.44]])
    a = torch.nn.functional.normalize(raw, dim=1).requires_grad_(True)
    positive = torch.zeros(4, 4, dtype=torch.bool)
    positive[0, 1] = positive[1, 0] = True
    negative = ~positive & ~torch.eye(4, dtype=torch.bool)
    loss = multi_similarity_loss(a @ a.T, positive, negative)
    loss.backward()
    # Views 0 and 1 (the only ones with a positive): view 3 is a negative more similar than
    # their positive and counts; view 2 is less similar than the positive minus epsilon
    # for both and gets no weight, so no gradient.
    s = a.detach() @ a.detach().T

    def row(i: int) -> torch.Tensor:
        return (
            torch.log1p(torch.exp(-2 * (s[i, 1 - i] - 0.5))) / 2
            + torch.log1p(torch.exp(50 * (s[i, 3] - 0.5))) / 50
        )

    assert loss.item() == pytest.approx(((row(0) + row(1)) / 2).item(), rel=1e-5)
    assert a.grad[2].abs().sum() == 0 and a.grad[3].abs().sum() > 0
    # Pairs that are all easy teach nothing.
    easy = torch.nn.functional.normalize(
        torch.tensor([[1.0, 0.0], [0.99, 0.1], [0.0, 1.0], [-1.0, 0.1]]), dim=1
    )
    assert multi_similarity_loss(easy @ easy.T, positive, negative).item() == 0.0


def test_reconstruction_is_l1_summed_over_range_and_intensity_averaged_over_pixels():
    clean = torch.zeros(1, 2, 1, 2)
    restored = torch.tensor([[[[1.0, 0.0]], [[0.5, -0.5]]]])
    # Pixel 0: |1| + |0.5|; pixel 1: |0| + |-0.5|; mean 1.0.
    assert reconstruction_loss(restored, clean).item() == pytest.approx(1.0)


class Scale(torch.nn.Module):
    """A stand-in LPR: descriptor = w * (mean of each channel)."""

    def __init__(self) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor(1.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.w * x.mean(dim=(2, 3))


def test_kl_task_loss_has_the_papers_direction_and_temperature():
    lpr = freeze(Scale())
    restored = torch.tensor([math.log(3.0), 0.0]).reshape(1, 2, 1, 1)  # softmax (3/4, 1/4)
    clean = torch.zeros(1, 2, 1, 1)  # softmax (1/2, 1/2)
    expected = 0.75 * math.log(0.75 / 0.5) + 0.25 * math.log(0.25 / 0.5)  # KL(restored || clean)
    assert task_loss(lpr, restored, clean).item() == pytest.approx(expected, rel=1e-6)
    # T = 2 halves the logits: softmax (sqrt 3, 1) / (sqrt 3 + 1).
    p = math.sqrt(3) / (math.sqrt(3) + 1)
    expected = p * math.log(p / 0.5) + (1 - p) * math.log((1 - p) / 0.5)
    assert task_loss(lpr, restored, clean, temperature=2.0).item() == pytest.approx(expected, rel=1e-6)
    assert task_loss(lpr, clean, clean).item() == pytest.approx(0.0, abs=1e-7)
    assert task_loss(lpr, restored, clean, kind="l2").item() == pytest.approx(math.log(3.0) ** 2)
    with pytest.raises(ValueError, match="unknown L_LTD kind"):
        task_loss(lpr, restored, clean, kind="cosine")


def test_task_loss_refuses_an_lpr_that_is_not_frozen():
    with pytest.raises(ValueError, match="frozen LPR"):
        task_loss(Scale(), torch.zeros(1, 2, 1, 1), torch.zeros(1, 2, 1, 1))


@pytest.mark.parametrize("kind", ["kl", "l2"])
def test_task_loss_gradients_reach_the_ldr_through_the_frozen_lpr_and_never_the_lpr(kind, tiny_ldr, tiny_lpr):
    lpr = freeze(tiny_lpr)
    before = {name: p.clone() for name, p in lpr.named_parameters()}
    optimiser = torch.optim.AdamW(tiny_ldr.parameters(), lr=1e-3)
    degraded, clean = torch.rand(2, 2, 16, 64), torch.rand(2, 2, 16, 64)
    # A low temperature, so that the KL term is clearly non-zero.
    loss = task_loss(lpr, tiny_ldr(degraded), clean, kind=kind, temperature=0.01)
    loss.backward()
    assert loss.item() > 0
    # Every LDR weight is reached, down to its first layer (weights behind a zero-initialised
    # layer get zero gradients on the first step, as they should, hence not every one > 0).
    assert all(p.grad is not None for p in tiny_ldr.parameters())
    assert tiny_ldr.stem.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in lpr.parameters())
    optimiser.step()
    assert all(torch.equal(p, before[name]) for name, p in lpr.named_parameters())


def test_task_weight_is_small_during_warm_up_then_the_papers():
    assert [task_weight(e) for e in (0, 29, 30, 199)] == [0.01, 0.01, 0.1, 0.1]
    assert task_weight(3, warmup_epochs=2, warmup=0.0, weight=1.0) == 1.0
