"""Vocabularies: caption text <-> a fixed number of integer token ids.

``blip`` captions use BLIP's own tokenizer (BERT-uncased WordPiece, 30,522 ids plus BLIP's two
special tokens), loaded with the model. ``template`` captions use :class:`ClosedVocabulary`, the
words of the template grammar itself: it ships inside lkbench, so it needs no download and no
optional package, and its ids are few (a small embedding table for the policy).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any, Protocol

import numpy as np

__all__ = ["Vocabulary", "ClosedVocabulary", "TokenizerVocabulary", "PAD_ID"]

PAD_ID = 0
"""Padding id of every vocabulary here (BERT's ``[PAD]`` is 0 as well)."""
_TOKEN = re.compile(r"\w+|[^\w\s]")
"""Words, and every punctuation mark on its own."""
_SPACE_BEFORE_PUNCTUATION = re.compile(r" ([^\w\s])")


class Vocabulary(Protocol):
    """Turns captions into ``(length,)`` int64 ids in ``[0, size - 1]`` and back."""

    size: int

    def encode(self, text: str, length: int) -> np.ndarray:
        """``length`` int64 ids: the caption's tokens, truncated, then padded with :data:`PAD_ID`."""

    def decode(self, ids: np.ndarray) -> str:
        """The text of ``ids`` (padding dropped)."""


class ClosedVocabulary:
    """A fixed word list: id 0 pads, id 1 stands for any word outside the list, words from 2.

    Text splits into words and single punctuation marks; :meth:`decode` joins them with spaces and
    none before punctuation, so ``decode(encode(t)) == t`` for text written that way with only
    listed words and no more than ``length`` tokens.
    """

    UNKNOWN = "[UNK]"

    def __init__(self, words: Iterable[str]):
        self.words: tuple[str, ...] = ("[PAD]", self.UNKNOWN, *sorted(set(words)))
        self._ids = {word: i for i, word in enumerate(self.words)}
        self.size = len(self.words)

    def tokens(self, text: str) -> list[str]:
        """The caption split the way :meth:`encode` splits it."""
        return _TOKEN.findall(text.lower())

    def encode(self, text: str, length: int) -> np.ndarray:
        ids = np.full(length, PAD_ID, dtype=np.int64)
        found = [self._ids.get(token, 1) for token in self.tokens(text)][:length]
        ids[: len(found)] = found
        return ids

    def decode(self, ids: np.ndarray) -> str:
        text = " ".join(self.words[int(i)] for i in np.asarray(ids) if int(i) != PAD_ID)
        return _SPACE_BEFORE_PUNCTUATION.sub(r"\1", text)


class TokenizerVocabulary:
    """A Hugging Face tokenizer (BLIP's BertTokenizer): captions re-tokenised without special tokens."""

    def __init__(self, tokenizer: Any):
        self._tokenizer = tokenizer
        self.size = len(tokenizer)
        if tokenizer.pad_token_id != PAD_ID:
            raise ValueError(f"tokenizer: pad id {tokenizer.pad_token_id} (allowed: {PAD_ID}, BERT's [PAD])")

    def encode(self, text: str, length: int) -> np.ndarray:
        ids = self._tokenizer(text, add_special_tokens=False, padding="max_length", truncation=True, max_length=length)[
            "input_ids"
        ]
        return np.asarray(ids, dtype=np.int64)

    def decode(self, ids: np.ndarray) -> str:
        return self._tokenizer.decode([int(i) for i in ids], skip_special_tokens=True)
