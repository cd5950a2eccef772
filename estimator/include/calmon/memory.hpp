#pragma once
// Where large working buffers live: in transparent huge pages, where the kernel offers them on
// request, and out of a core's caches once that core is done with them.
//
// The batch's chunks (tens of MB each, kept from pass to pass) and its in-memory observations
// (GB) take a page fault per 4 KiB when first written, which is dear on a virtual machine.
// Debian's kernels default to transparent huge pages "madvise" (only where asked), so they are
// asked for here, for these buffers alone: a hint that changes no value, only how the memory is
// mapped (where huge pages are off or unavailable, nothing happens).
//
// A buffer that two threads hand back and forth (one fills it, the other reads it) is evicted by
// its reader before it goes back (the streamed batch), or written with non-temporal stores (the
// two-thread monitor's batches, StreamedArray): otherwise each of the writer's stores must first
// take its line back from the reader's core, and the reader each line from the writer's. On
// 2026-12-25's host, whose cores hand a line over in about 0.5-1 us, the monitor's batches
// written with plain stores made two threads x0.65-0.70 of one, and with non-temporal ones
// x1.40-1.56 (README, Speed of the monitor).
#include <algorithm>
#include <cstddef>
#include <memory>
#include <new>
#include <type_traits>
#include <vector>

namespace calmon {

/// Asks for huge pages on the 2 MiB-aligned part of [p, p + bytes) (none if it is smaller).
/// The memory must not be touched yet for the advice to apply to it at its first write.
void advise_huge_pages(void* p, std::size_t bytes) noexcept;

/// Drops the cache lines of [p, p + bytes) from every core's caches (clflush; nothing where the
/// CPU has no such instruction). For a buffer one thread has read and another will write next:
/// without it, each of the writer's stores must first take its line back from the reader's core.
void evict_from_cache(const void* p, std::size_t bytes) noexcept;

/// v.reserve(n), with the new room (if any was made) in huge pages: call before the first write
/// of a large buffer. The values are those of reserve; only the mapping differs.
template <class T>
void reserve_huge(std::vector<T>& v, std::size_t n) {
  if (v.capacity() >= n) return;
  if (v.empty()) {
    v = std::vector<T>();  // nothing kept: the old room is freed before the new is taken
  }
  v.reserve(n);
  advise_huge_pages(v.data() + v.size(), (v.capacity() - v.size()) * sizeof(T));
}

/// Copies `bytes` (a multiple of 8, both 8-byte aligned) from src to dst with non-temporal
/// stores: the lines go to memory without being read first or kept in this core's caches (a
/// plain copy where the CPU has none, or under ThreadSanitizer, which does not see them).
void stream_copy(void* dst, const void* src, std::size_t bytes) noexcept;

/// Orders the non-temporal stores made before it before any store after it (sfence): call it
/// before handing what they wrote to another thread.
void stream_fence() noexcept;

/// A growable array of T that one thread fills and another reads: each element is written with
/// non-temporal stores (stream_copy), so the reader takes it from memory rather than line by line
/// from the writer's core, and the writer, when the array comes back for reuse, takes no line
/// back from the reader's. T is copied bytewise over an element constructed when the room was
/// made: T must be so copyable (the Observation: scalars and Eigen's fixed-size matrices, which
/// own nothing) and trivially destructible. push_back; the caller publishes with stream_fence()
/// (and a lock) before another thread reads.
template <class T>
class StreamedArray {
  static_assert(std::is_trivially_destructible_v<T> && std::is_copy_constructible_v<T> && sizeof(T) % 8 == 0 &&
                alignof(T) >= 8);

 public:
  StreamedArray() = default;
  StreamedArray(StreamedArray&& o) noexcept : data_(std::move(o.data_)), size_(o.size_), capacity_(o.capacity_) {
    o.size_ = o.capacity_ = 0;
  }
  StreamedArray& operator=(StreamedArray&& o) noexcept {
    data_ = std::move(o.data_);
    size_ = o.size_;
    capacity_ = o.capacity_;
    o.size_ = o.capacity_ = 0;
    return *this;
  }
  void push_back(const T& x) {
    if (size_ == capacity_) grow();
    stream_copy(data_.get() + size_, &x, sizeof(T));
    ++size_;
  }
  const T& operator[](std::size_t i) const { return data_[i]; }
  std::size_t size() const { return size_; }
  std::size_t capacity() const { return capacity_; }
  bool empty() const { return size_ == 0; }
  void clear() { size_ = 0; }

 private:
  struct Free {
    void operator()(T* p) const { ::operator delete[](p, std::align_val_t{64}); }
  };
  void grow() {
    const std::size_t cap = std::max<std::size_t>(64, 2 * capacity_);
    std::unique_ptr<T[], Free> d(static_cast<T*>(::operator new[](cap * sizeof(T), std::align_val_t{64})));
    std::uninitialized_copy_n(data_.get(), size_, d.get());
    std::uninitialized_default_construct_n(d.get() + size_, cap - size_);
    data_ = std::move(d);
    capacity_ = cap;
  }
  std::unique_ptr<T[], Free> data_;
  std::size_t size_ = 0, capacity_ = 0;
};

}  // namespace calmon
