"""Device buffers kept between frames: reallocated only when a frame needs more room."""
from __future__ import annotations

import mmap

import numpy as np

from ..errors import DeviceError
from .opencl import release_queue

FILL_UPLOAD_BYTES = 1024      # arrays up to this size are uploaded as fills (upload)
HUGE_PAGE = 2 << 20           # buffers of at least this size, on a CPU device: in huge pages


def huge_page_block(nbytes: int) -> np.ndarray:
    """nbytes of zeroed anonymous memory, starting on a 2 MiB boundary, that the kernel is
    asked to back with transparent huge pages (madvise MADV_HUGEPAGE; where the system
    allows them: Linux's "madvise" or "always" setting)."""
    if hasattr(mmap, "MAP_PRIVATE"):
        # (private: a shared anonymous mapping is shmem, which takes no huge pages here)
        region = mmap.mmap(-1, nbytes + HUGE_PAGE, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
        if hasattr(mmap, "MADV_HUGEPAGE"):
            region.madvise(mmap.MADV_HUGEPAGE)
        whole = np.frombuffer(region, np.uint8)
    else:                                       # (no POSIX mmap: plain host memory)
        whole = np.zeros(nbytes + HUGE_PAGE, np.uint8)
    start = -whole.ctypes.data % HUGE_PAGE
    return whole[start:start + nbytes]


def check_device_memory(scene, need: dict, global_bytes: int, alloc_bytes: int,
                        device: str) -> None:
    """DeviceError, naming the size and the limit, when the device buffers a render needs
    cannot fit: `need` maps what ('a 8192x8192 image', '5780000 triangles') to (total bytes,
    bytes of its largest single buffer). Checked before anything is allocated, so that no
    allocation fails half-way (PoCL reports CL_MEM_OBJECT_ALLOCATION_FAILURE, or nothing)."""
    mib = 2**20
    for what, (_, largest) in need.items():
        if largest > alloc_bytes:
            raise DeviceError(
                f"{scene.source}: {what}: {largest / mib:.0f} MiB in one device buffer, more "
                f"than the {alloc_bytes / mib:.0f} MiB one allocation may take on {device}: "
                "reduce the resolution or the triangle count")
    total = sum(t for t, _ in need.values())
    if total > global_bytes:
        parts = " and ".join(need)
        raise DeviceError(
            f"{scene.source}: {parts}: about {total / mib:.0f} MiB of device memory, "
            f"more than the {global_bytes / mib:.0f} MiB of {device}: reduce the resolution "
            "or the triangle count")


class DeviceBuffers:
    """Named device buffers. On a CPU device a buffer of HUGE_PAGE bytes or more lies in
    host memory in huge pages (huge_page_block, CL_MEM_USE_HOST_PTR: PoCL's kernels then
    use it in place): the kernels' scattered reads of triangle records, setups and lists
    miss the TLB far less (a 4 KiB page per record read at a million triangles). PoCL's
    own allocations get 4 KiB pages. Such a buffer replaced by a larger one is kept until
    release_retired() (after the frame's wait): its host memory must outlive the commands
    already enqueued on it. A refused host allocation is a DeviceError."""

    def __init__(self, context):
        import pyopencl as cl
        self._cl = cl
        self.context = context
        self.device = context.devices[0]
        self._buffers: dict[str, object] = {}
        self._sizes: dict[str, int] = {}
        self._rows: dict[str, tuple] = {}      # upload_rows: name -> (buffer, bytes)
        self._host_memory = bool(self.device.type & cl.device_type.CPU)
        self._retired: list = []

    def get(self, name: str, nbytes: int):
        """A buffer of at least nbytes (>= 16), reused while it is large enough."""
        buf = self._buffers.get(name)
        if buf is not None and self._sizes[name] >= nbytes:  # (a frame asks ~20 times)
            return buf
        nbytes = max(int(nbytes), 16)
        if self._sizes.get(name, 0) < nbytes:
            if nbytes > self.device.max_mem_alloc_size:
                raise DeviceError(
                    f"buffer {name!r} needs {nbytes / 2**20:.1f} MiB, more than the "
                    f"{self.device.max_mem_alloc_size / 2**20:.0f} MiB one allocation may take "
                    f"on {self.device.name.strip()}: reduce the resolution or the triangle count")
            total = sum(self._sizes.values()) - self._sizes.get(name, 0) + nbytes
            if total > self.device.global_mem_size:
                raise DeviceError(
                    f"the scene needs {total / 2**30:.2f} GiB of device memory, more than the "
                    f"{self.device.global_mem_size / 2**30:.2f} GiB of {self.device.name.strip()}")
            mf, host = self._cl.mem_flags, None
            if self._host_memory and nbytes >= HUGE_PAGE:
                try:
                    host = huge_page_block(nbytes)      # (address space only, until touched)
                except (OSError, MemoryError) as e:
                    raise DeviceError(
                        f"buffer {name!r} needs {nbytes / 2**20:.1f} MiB of host memory, which "
                        f"the system refused ({e}): reduce the resolution or the triangle "
                        "count") from None
            old = self._buffers.pop(name, None)
            if old is not None and old.hostbuf is not None:   # (PoCL's own memory it keeps
                self._retired.append(old)                     # for the commands on it itself)
            self._buffers[name] = (
                self._cl.Buffer(self.context, mf.READ_WRITE | mf.USE_HOST_PTR, hostbuf=host)
                if host is not None else self._cl.Buffer(self.context, mf.READ_WRITE, nbytes))
            self._sizes[name] = nbytes
        return self._buffers[name]

    def release_retired(self) -> None:
        """Lets go of the buffers that larger ones replaced: call once the queue has run
        everything enqueued before (the frame's wait)."""
        self._retired.clear()

    def size(self, name: str) -> int:
        """Bytes allocated for buffer `name` (0: none yet)."""
        return self._sizes.get(name, 0)

    def upload(self, queue, name: str, array: np.ndarray):
        """Copies `array` into the buffer `name`. Small arrays (setup records, a frame's
        lists) go without waiting for the queue (a private copy travels, so the caller may
        reuse its array); large ones (geometry) block. Records of a few hundred bytes (a
        frame's View, FrameView and LightData rows) go as fills of their bytes: PoCL takes
        ~60 us for a write command however small (a round trip to its worker thread), ~7 us
        for a fill, which copies its pattern (at most 128 bytes) into the command."""
        if 0 < array.nbytes <= FILL_UPLOAD_BYTES:
            data = np.ascontiguousarray(array).tobytes()
            buf = self.get(name, -(-len(data) // 128) * 128)
            self._fill_bytes(queue, buf, data, 0, len(data))
            return buf
        small = array.nbytes <= 1 << 20
        array = np.array(array, order="C", copy=True) if small else np.ascontiguousarray(array)
        buf = self.get(name, array.nbytes)
        if array.nbytes:
            release_queue(queue)        # (PoCL's write waited for held commands: a deadlock)
            self._cl.enqueue_copy(queue, buf, array, is_blocking=not small)
        return buf

    def _fill_bytes(self, queue, buf, data: bytes, start: int, end: int) -> None:
        """data[start:end] into buf at the same offsets, as fills of at most 128 bytes (a
        fill's pattern is a power of two long, its offset a multiple of it): start a
        multiple of 16, the bytes past the data's end in the last one zeros."""
        at = start
        while at < end:
            size = 128
            while at % size or at + size // 2 >= end and size > 16:
                size //= 2
            chunk = data[at:at + size]
            if len(chunk) < size:
                chunk += bytes(size - len(chunk))
            self._cl.enqueue_fill_buffer(queue, buf, np.frombuffer(chunk, np.uint8), at, size)
            at += size

    def upload_rows(self, queue, name: str, array: np.ndarray):
        """upload for a frame's setup rows, which no kernel writes (View, FrameView,
        LightData): skipped while the buffer still holds these very bytes (a still camera
        and scene: each upload is a few PoCL commands, ~0.1 ms of the host's frame), and
        where only some 16-byte lines differ from the bytes it holds (a new imaging event:
        cl/tb_types.h keeps each record's event in 32 bytes), only their runs go up."""
        data = np.ascontiguousarray(array).tobytes()
        last = self._rows.get(name)
        buf = self._buffers.get(name)
        if last is not None and last[0] is buf:
            if last[1] == data:
                return buf
            if len(last[1]) == len(data) and len(data) <= FILL_UPLOAD_BYTES:
                lines = [i for i in range(0, len(data), 16) if data[i:i + 16] != last[1][i:i + 16]]
                run_start = lines[0]
                for i, line in enumerate(lines):
                    if i + 1 == len(lines) or lines[i + 1] != line + 16:
                        self._fill_bytes(queue, buf, data, run_start, line + 16)
                        if i + 1 < len(lines):
                            run_start = lines[i + 1]
                self._rows[name] = (buf, data)
                return buf
        buf = self.upload(queue, name, array)
        self._rows[name] = (buf, data)
        return buf

    @property
    def total_bytes(self) -> int:
        return sum(self._sizes.values())
