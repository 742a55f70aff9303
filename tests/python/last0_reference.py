"""LaST0's state-token path, reimplemented from its released code (buaaplay/last0) as the
independent reference the tests compare lastcot's tokenizer with (stages/tokenize/tokenizer.h
cites the files): imported by tests/python/last0_export_conformance_test.py and by the script
stages/tokenize/tokenize_test.cc runs."""
import re

import numpy as np


class JanusLikeTokenizer:
    """LaST0's tokenizer as far as its state path reaches: `base` tokens of Janus' own (state ids
    never land there), then the 256 <action_i> tokens processing_vlm.py adds, then the 3 latent
    tokens (<|latent_start|>, <|latent_pad|>, <|latent_end|>) that need_to_sub=3 skips."""

    def __init__(self, base):
        extra = [f"<action_{i}>" for i in range(256)]
        extra += ["<|latent_start|>", "<|latent_pad|>", "<|latent_end|>"]
        self.names = {base + i: t for i, t in enumerate(extra)}
        self.ids = {t: i for i, t in self.names.items()}
        self.length = base + len(extra)

    def __len__(self):
        return self.length

    def decode(self, ids):
        return "".join(self.names[int(i)] for i in ids)

    def encode(self, text, add_special_tokens=False):
        return [self.ids[t] for t in re.findall(r"<[^>]*>", text)]


class Last0ActionTokenizer:
    """janus/models/action_tokenizer.py: __init__ and __call__."""

    def __init__(self, tokenizer, need_to_sub=0, bins=256, min_action=-1, max_action=1):
        self.tokenizer, self.n_bins = tokenizer, bins
        self.min_action, self.max_action = min_action, max_action
        self.bins = np.linspace(min_action, max_action, self.n_bins)
        self.my_vocab_size = len(self.tokenizer) - need_to_sub

    def __call__(self, action):
        action = np.clip(action, a_min=float(self.min_action), a_max=float(self.max_action))
        discretized_action = np.digitize(action, self.bins)
        return self.tokenizer.decode(list(self.my_vocab_size - discretized_action))
