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
// its reader before it goes back: otherwise each of the writer's stores must first take its line
// back from the reader's core (the two-thread monitor and the streamed batch, README).
#include <cstddef>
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

}  // namespace calmon
