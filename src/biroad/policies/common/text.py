"""Offline instruction encoding: a word vocabulary with learned embeddings.

The suite's instructions are a handful of short sentences, one per task family, identical for both
role configurations. A learned embedding per word (plus a position embedding and one self-attention
layer in the policy) encodes them without downloading a language model; the vocabulary is built from
the training data's instructions and saved in the policy's config, so a checkpoint needs nothing else.
Words outside the vocabulary map to ``<unk>``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import torch

PAD, UNK = "<pad>", "<unk>"


def words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


def build_vocab(instructions: Sequence[str]) -> tuple[str, ...]:
    return (PAD, UNK, *sorted({w for s in instructions for w in words(s)}))


class Tokenizer:
    def __init__(self, vocab: Sequence[str], max_len: int) -> None:
        self.vocab = tuple(vocab)
        self.index = {w: i for i, w in enumerate(self.vocab)}
        self.max_len = max_len

    def __call__(self, texts: Sequence[str], device: torch.device | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Token ids ``(B, L)`` and a padding mask ``(B, L)`` (True = padding)."""
        unk = self.index[UNK]
        ids = torch.zeros(len(texts), self.max_len, dtype=torch.long)
        for i, t in enumerate(texts):
            toks = [self.index.get(w, unk) for w in words(t)][: self.max_len] or [unk]
            ids[i, : len(toks)] = torch.tensor(toks)
        ids = ids.to(device) if device is not None else ids
        return ids, ids == self.index[PAD]


class InstructionEmbedding(torch.nn.Module):
    """One vector per instruction: the mean of learned embeddings of its words (a vocabulary of ``instructions``)."""

    def __init__(self, instructions: Sequence[str], dim: int) -> None:
        super().__init__()
        vocab = build_vocab(instructions or ("",))
        self.tokenizer = Tokenizer(vocab, max([len(words(t)) for t in instructions] + [1]))
        self.embed = torch.nn.Embedding(len(vocab), dim)

    def forward(self, texts: Sequence[str], device: torch.device | None = None) -> torch.Tensor:
        ids, pad = self.tokenizer(list(texts), device=device)
        keep = (~pad).float()[..., None]
        return (self.embed(ids) * keep).sum(1) / keep.sum(1).clamp(min=1.0)  # (B, dim)
