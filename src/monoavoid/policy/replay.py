"""Prioritised replay (proportional, sum tree) for any capacity, powers of two or not, with its own generator."""

from __future__ import annotations

import numpy as np


class SumTree:
    """Binary sum tree over `capacity` leaves stored in an array of size 2 * size (size = next power of two).

    Leaves past `capacity` stay 0 and are never sampled (the surrogate study's crash came from assuming
    capacity is a power of two)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.size = 1 << (capacity - 1).bit_length()
        self.tree = np.zeros(2 * self.size)

    def update(self, index: np.ndarray, value: np.ndarray) -> None:
        index = np.asarray(index, np.int64)
        if np.any((index < 0) | (index >= self.capacity)):
            raise IndexError(f"leaf index out of range 0..{self.capacity - 1}")
        node = index + self.size
        self.tree[node] = value
        node //= 2
        while np.any(node >= 1):
            node = np.unique(node[node >= 1])
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1]
            node //= 2

    @property
    def total(self) -> float:
        return float(self.tree[1])

    def leaf(self, index: np.ndarray) -> np.ndarray:
        return self.tree[np.asarray(index) + self.size]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf indices where the cumulative sum first exceeds `mass` (each in [0, total))."""
        node = np.ones(len(mass), np.int64)
        mass = np.asarray(mass, float).copy()
        while np.any(node < self.size):
            left = 2 * node
            go_right = mass >= self.tree[left]
            mass = np.where(go_right, mass - self.tree[left], mass)
            node = np.where(go_right, left + 1, left)
        return np.minimum(node - self.size, self.capacity - 1)


class PrioritizedReplay:
    """Stores (obs, action, n-step return, discount, next obs); samples with P(i) ~ p_i^alpha, weights (N P)^-beta."""

    def __init__(self, capacity: int, obs_dim: int, alpha: float = 0.5, seed: int = 0) -> None:
        self.capacity = capacity
        self.tree = SumTree(capacity)
        self.alpha = alpha
        self.rng = np.random.default_rng(seed)
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)  # n-step return
        self.discount = np.zeros(capacity, np.float32)  # gamma^n, 0 if the episode ended in the window
        self.position = 0
        self.count = 0
        self.max_priority = 1.0

    def __len__(self) -> int:
        return self.count

    def add(self, obs: np.ndarray, action: int, reward: float, discount: float, next_obs: np.ndarray) -> None:
        i = self.position
        self.obs[i], self.action[i], self.reward[i], self.discount[i], self.next_obs[i] = (
            obs, action, reward, discount, next_obs)
        self.tree.update(np.array([i]), np.array([self.max_priority**self.alpha]))
        self.position = (i + 1) % self.capacity
        self.count = min(self.count + 1, self.capacity)

    def sample(self, batch: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
        """(indices, importance weights normalised to max 1), stratified over the total priority."""
        total = self.tree.total
        edges = np.linspace(0, total, batch + 1)
        mass = self.rng.uniform(edges[:-1], edges[1:])
        # rounding in the descent could reach a padding leaf past the stored transitions (priority 0)
        index = np.minimum(self.tree.find(np.minimum(mass, np.nextafter(total, 0))), self.count - 1)
        probs = self.tree.leaf(index) / total
        weights = (self.count * probs) ** (-beta)
        return index, (weights / weights.max()).astype(np.float32)

    def update_priorities(self, index: np.ndarray, priorities: np.ndarray) -> None:
        priorities = np.maximum(np.asarray(priorities, float), 1e-6)
        self.max_priority = max(self.max_priority, float(priorities.max()))
        self.tree.update(index, priorities**self.alpha)

    def save(self, path) -> None:
        """Write the stored transitions, priorities and sampling state to `path` (.npz) atomically."""
        import json
        import os
        from pathlib import Path

        path = Path(path)
        n = self.count
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as handle:
            np.savez(handle, obs=self.obs[:n], next_obs=self.next_obs[:n], action=self.action[:n],
                     reward=self.reward[:n], discount=self.discount[:n], leaves=self.tree.leaf(np.arange(n)),
                     meta=np.array(json.dumps({"position": self.position, "count": n, "max_priority": self.max_priority,
                                               "capacity": self.capacity, "alpha": self.alpha,
                                               "rng": self.rng.bit_generator.state})))
        os.replace(tmp, path)

    def load(self, path) -> None:
        """Restore what `save` wrote; raises ValueError when the file was written with another capacity or alpha."""
        import json

        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            if meta["capacity"] != self.capacity or meta["alpha"] != self.alpha:
                raise ValueError(f"{path} holds a replay buffer of capacity {meta['capacity']} and alpha "
                                 f"{meta['alpha']}, not {self.capacity} and {self.alpha}; delete it to start with an "
                                 "empty buffer")
            n = meta["count"]
            self.obs[:n], self.next_obs[:n], self.action[:n] = data["obs"], data["next_obs"], data["action"]
            self.reward[:n], self.discount[:n] = data["reward"], data["discount"]
            self.tree = SumTree(self.capacity)
            if n:
                self.tree.update(np.arange(n), data["leaves"])
        self.position, self.count, self.max_priority = meta["position"], n, meta["max_priority"]
        self.rng.bit_generator.state = meta["rng"]
