"""sim.draws: draws in blocks are the generator's sequence, taken a step at a time."""

import pytest
import torch

from hoidata.errors import ConfigError
from sim.draws import DrawBlock


@pytest.mark.parametrize("kind, draw", [("uniform", torch.rand), ("normal", torch.randn)])
def test_blocks_are_the_generators_sequence(kind, draw):
    block = DrawBlock(kind, (3, 2), torch.Generator().manual_seed(7), steps=4)
    taken = torch.stack([block.next() for _ in range(10)])  # crosses two block boundaries
    gen = torch.Generator().manual_seed(7)
    expected = torch.cat([draw((4, 3, 2), generator=gen) for _ in range(3)])[:10]
    assert torch.equal(taken, expected)
    assert all(block.next().is_contiguous() for _ in range(5))


def test_blocks_shrink_for_many_envs():
    from sim.draws import MAX_BLOCK_VALUES

    assert DrawBlock("normal", (16, 127), torch.Generator()).steps == 64
    many = DrawBlock("normal", (4096, 127), torch.Generator().manual_seed(2))
    assert many.steps == MAX_BLOCK_VALUES // (4096 * 127) == 2
    huge = DrawBlock("uniform", (MAX_BLOCK_VALUES + 1,), torch.Generator())
    assert huge.steps == 1 and huge.next().shape == (MAX_BLOCK_VALUES + 1,)


def test_same_seed_same_draws_and_errors():
    a = DrawBlock("normal", (5,), torch.Generator().manual_seed(1))
    b = DrawBlock("normal", (5,), torch.Generator().manual_seed(1))
    assert all(torch.equal(a.next(), b.next()) for _ in range(100))
    with pytest.raises(ConfigError, match="'normal', 'uniform'"):
        DrawBlock("gauss", (5,), torch.Generator())
    with pytest.raises(ConfigError, match="steps"):
        DrawBlock("normal", (5,), torch.Generator(), steps=0)
