"""PyTorch views of a generated dataset: grounding samples and policy samples.

- `GroundingDataset(root)`: one sample per (observation, candidate atom): images of every camera,
  the predicate's id, the canonical views of its arguments (zero-filled up to arity 2), truth.
  Iterating it in order gives the natural distribution (what evaluation must use);
  `balanced_sampler()` gives training-time sampling weights that equalise (predicate, truth)
  classes without changing the dataset.
- `PolicyDataset(root)`: one sample per observation: images, proprioception, the action's id,
  the canonical views of its arguments (zero-filled up to 3), the next keypoint.

Images are float tensors: rgb (C, 3, H, W) in [0, 1], depth (C, 1, H, W) metres, mask (C, H, W)
int64 instance ids, cameras in the file's order. Files are opened lazily in each worker process.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset, WeightedRandomSampler

from planner.vocabulary import action_id, predicate_id, vocabulary
from sim.dataset import DatasetError, EpisodeFile, episode_files


class _Episodes:
    """Lazily opened episode files (per process) with their step counts."""

    def __init__(self, root: str | Path, split: str | None = None):
        root = Path(root)
        base = root / split if split else root
        self.paths = episode_files(base)
        if not self.paths:
            raise DatasetError(f"{base}: no episode files")
        self._open: dict[int, EpisodeFile] = {}
        self.headers = [self.file(i) for i in range(len(self.paths))]  # validates every header once
        self.steps = np.array([len(h) for h in self.headers])

    def file(self, i: int) -> EpisodeFile:
        if i not in self._open:
            self._open[i] = EpisodeFile(self.paths[i])
        return self._open[i]

    def __getstate__(self):  # DataLoader workers reopen their own handles
        state = dict(self.__dict__)
        state["_open"] = {}
        return state

    def images(self, i: int, t: int, cameras) -> dict[str, torch.Tensor]:
        obs = self.file(i).observation(t, cameras)
        cams = list(obs.cameras.values())
        return {
            "rgb": torch.from_numpy(np.stack([c.rgb for c in cams])).permute(0, 3, 1, 2).float() / 255.0,
            "depth": torch.from_numpy(np.stack([c.depth for c in cams]))[:, None].float(),
            "mask": torch.from_numpy(np.stack([c.mask for c in cams]).astype(np.int64)),
            "q": torch.from_numpy(obs.q).float(),
            "gripper": torch.tensor([obs.gripper], dtype=torch.float32),
            "ee_pose": torch.from_numpy(obs.ee_pose).float(),
        }

    def references(self, i: int, names, slots: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(slots, 3, S, S) canonical views of `names`, zero-filled; (slots,) bool validity."""
        refs = self.file(i).references
        S = next(iter(refs.values())).shape[0]
        out = torch.zeros(slots, 3, S, S)
        valid = torch.zeros(slots, dtype=torch.bool)
        for k, n in enumerate(names):
            out[k] = torch.from_numpy(refs[n]).permute(2, 0, 1).float() / 255.0
            valid[k] = True
        return out, valid


class GroundingDataset(Dataset):
    """(observation, atom) samples over every candidate atom of every step (see the module doc)."""

    def __init__(self, root: str | Path, split: str | None = None, cameras=None, predicates=None):
        self.episodes = _Episodes(root, split)
        self.cameras = cameras
        names = vocabulary()[0]
        keep = set(names if predicates is None else predicates)
        unknown = keep - set(names)
        if unknown:
            raise ValueError(f"unknown predicate(s) {sorted(unknown)}; known: {', '.join(names)}")
        # per file: indices of the kept candidate atoms
        self.atoms = [np.array([j for j, a in enumerate(h.atoms) if a.predicate in keep], dtype=np.int64)
                      for h in self.episodes.headers]
        sizes = self.episodes.steps * np.array([len(a) for a in self.atoms])
        self.offsets = np.concatenate([[0], np.cumsum(sizes)])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def _locate(self, index: int) -> tuple[int, int, int]:
        if not 0 <= index < len(self):
            raise IndexError(index)
        i = int(np.searchsorted(self.offsets, index, side="right") - 1)
        t, k = divmod(index - int(self.offsets[i]), len(self.atoms[i]))
        return i, t, int(self.atoms[i][k])

    def __getitem__(self, index: int) -> dict:
        i, t, j = self._locate(index)
        ep = self.episodes.file(i)
        atom = ep.atoms[j]
        sample = self.episodes.images(i, t, self.cameras)
        refs, valid = self.episodes.references(i, atom.args, 2)
        sample.update(predicate=torch.tensor(predicate_id(atom.predicate)), arguments=refs, argument_valid=valid,
                      truth=torch.tensor(float(ep.state(t)[j])))
        return sample

    def labels(self) -> tuple[np.ndarray, np.ndarray]:
        """(predicate id, truth) of every sample, in dataset order (reads only the state arrays)."""
        pids, truths = [], []
        for i, h in enumerate(self.episodes.headers):
            ids = np.array([predicate_id(h.atoms[j].predicate) for j in self.atoms[i]])
            states = h.states()[:, self.atoms[i]]
            pids.append(np.tile(ids, len(states)))
            truths.append(states.reshape(-1))
        return np.concatenate(pids), np.concatenate(truths)

    def balanced_sampler(self, num_samples: int | None = None, seed: int = 0) -> WeightedRandomSampler:
        """Training-time sampler: every (predicate, truth) class gets the same total weight.
        Evaluate on the dataset itself (natural distribution), never through this sampler."""
        pids, truths = self.labels()
        cls = pids * 2 + truths.astype(int)
        counts = np.bincount(cls, minlength=2 * len(vocabulary()[0]))
        weights = 1.0 / counts[cls]
        gen = torch.Generator().manual_seed(seed)
        return WeightedRandomSampler(torch.from_numpy(weights), num_samples or len(weights), replacement=True,
                                     generator=gen)


class PolicyDataset(Dataset):
    """One sample per observation: images, proprioception, action, argument views, next keypoint."""

    MAX_ARGS = 3

    def __init__(self, root: str | Path, split: str | None = None, cameras=None):
        self.episodes = _Episodes(root, split)
        self.cameras = cameras
        self.offsets = np.concatenate([[0], np.cumsum(self.episodes.steps)])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        i = int(np.searchsorted(self.offsets, index, side="right") - 1)
        t = index - int(self.offsets[i])
        ep = self.episodes.file(i)
        action, kp = ep.action(t), ep.next_keypoint(t)
        sample = self.episodes.images(i, t, self.cameras)
        refs, valid = self.episodes.references(i, action.args, self.MAX_ARGS)
        sample.update(action=torch.tensor(action_id(action.name)), arguments=refs, argument_valid=valid,
                      position=torch.from_numpy(kp.position).float(), quaternion=torch.from_numpy(kp.quaternion).float(),
                      gripper_open=torch.tensor(float(kp.gripper_open)),
                      is_keypoint=torch.tensor(bool(ep.is_keypoint[t])))
        return sample
