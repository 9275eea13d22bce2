"""Host-to-device copies that do not wait for the device (:func:`gcl.transfer.to_device`)."""

import contextlib
import warnings

import pytest
import torch

from gcl.transfer import to_device

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@contextlib.contextmanager
def counting_syncs():
    """A list that fills with one message per CUDA stream sync inside the block (``set_sync_debug_mode``)."""
    syncs: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            yield syncs
        finally:
            torch.cuda.set_sync_debug_mode("default")
            # (the mode's first use also warns that it is a prototype)
            syncs += [str(w.message) for w in caught if "called a synchronizing" in str(w.message)]


def test_to_device_is_tensor_to_on_the_cpu():
    x = torch.arange(6).reshape(2, 3)
    assert to_device(x, "cpu") is x and to_device(x, None) is x
    copied = to_device(x, "cpu", copy=True)
    assert copied is not x and copied.data_ptr() != x.data_ptr() and torch.equal(copied, x)
    y = to_device(x, "cpu", torch.float32)
    assert y.dtype == torch.float32 and torch.equal(y, x.float())


@cuda
def test_to_device_copies_to_the_gpu_without_waiting_for_it():
    device = torch.device("cuda")
    x = torch.randn(1000)
    with counting_syncs() as syncs:
        torch.cuda._sleep(50_000_000)  # a kernel still running when the copy is queued
        y = to_device(x, device)
        z = to_device(x, device, torch.float64)
    assert not syncs, syncs
    assert y.device.type == "cuda" and z.dtype == torch.float64
    assert torch.equal(y.cpu(), x) and torch.equal(z.cpu(), x.double())
    with counting_syncs() as syncs:
        x.to(device)  # what it replaces: a pageable copy syncs
    assert syncs
