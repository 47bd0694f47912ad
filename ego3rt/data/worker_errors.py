"""Bad input met inside a DataLoader worker reaches the user as the same one-line UserError as without workers.

PyTorch re-raises a worker's exception in the main process with the worker's whole traceback
folded into the message (``Caught UserError in DataLoader worker process 0. Original
Traceback ...``). Instead, the worker hands the message back as a :class:`LoadFailure` in place
of the batch, and :class:`ReportingLoader` raises it in the main process as a plain UserError::

    worker:  WorkerSafe(dataset)[key]  -- UserError --> LoadFailure(message)
             collate_or_failure([...])               -> the first LoadFailure, else collate(...)
    main:    ReportingLoader.__iter__                 -> UserError(message)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from torch.utils.data import DataLoader, Dataset, get_worker_info

from ego3rt.errors import UserError


@dataclass(frozen=True)
class LoadFailure:
    """A sample (or batch) that could not be loaded; ``message`` is the UserError's one line."""

    message: str


class WorkerSafe(Dataset):
    """``dataset`` whose UserErrors become :class:`LoadFailure` values inside worker processes.

    In the main process (``workers=0``) the UserError is raised as usual.
    """

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: Any) -> Any:
        try:
            return self.dataset[key]
        except UserError as error:
            if get_worker_info() is None:
                raise
            return LoadFailure(str(error))

    def __getattr__(self, name: str) -> Any:  # records, index, split, ... of the wrapped dataset
        if name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)


class collate_or_failure:
    """``collate`` that passes on the first :class:`LoadFailure` of a batch instead of collating it.

    A class, not a closure: loader workers started with ``spawn`` or ``forkserver`` (the default on
    macOS, or under a spawned parent) receive the collate function pickled."""

    def __init__(self, collate: Callable[[list[Any]], Any]) -> None:
        self.collate = collate

    def __call__(self, samples: list[Any]) -> Any:
        for sample in samples:
            if isinstance(sample, LoadFailure):
                return sample
        return self.collate(samples)


class ReportingLoader(DataLoader):
    """A DataLoader that raises a worker's :class:`LoadFailure` as a one-line UserError."""

    def __iter__(self) -> Iterator[Any]:  # type: ignore[override]
        for batch in super().__iter__():
            if isinstance(batch, LoadFailure):
                raise UserError(batch.message)
            yield batch
