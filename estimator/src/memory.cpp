#include "calmon/memory.hpp"

#include <sys/mman.h>

#include <cstdint>
#include <cstring>
#if defined(__x86_64__) || defined(__i386__)
#include <emmintrin.h>  // _mm_clflush (SSE2, in every x86-64)
#endif

namespace calmon {

void advise_huge_pages(void* p, std::size_t bytes) noexcept {
#ifdef MADV_HUGEPAGE
  constexpr std::uintptr_t kHuge = std::uintptr_t{2} << 20;
  const auto begin = (reinterpret_cast<std::uintptr_t>(p) + kHuge - 1) & ~(kHuge - 1);
  const auto end = (reinterpret_cast<std::uintptr_t>(p) + bytes) & ~(kHuge - 1);
  // A refusal (huge pages off, an old kernel) leaves the memory as it is: nothing to report.
  if (end > begin) (void)madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#else
  (void)p;
  (void)bytes;
#endif
}

void evict_from_cache(const void* p, std::size_t bytes) noexcept {
#if defined(__x86_64__) || defined(__i386__)
  constexpr std::size_t kLine = 64;  // x86-64's line; a CPU with longer lines flushes some twice
  const auto* c = static_cast<const char*>(p);
  for (std::size_t i = 0; i < bytes; i += kLine) _mm_clflush(c + i);
  if (bytes > 0) _mm_clflush(c + bytes - 1);
#else
  (void)p;
  (void)bytes;
#endif
}

void stream_copy(void* dst, const void* src, std::size_t bytes) noexcept {
#if defined(__x86_64__) && !defined(__SANITIZE_THREAD__)
  auto* d = static_cast<long long*>(dst);
  const auto* s = static_cast<const char*>(src);
  for (std::size_t i = 0; i < bytes / 8; ++i) {
    long long w;
    std::memcpy(&w, s + 8 * i, 8);
    _mm_stream_si64(d + i, w);
  }
#else
  std::memcpy(dst, src, bytes);
#endif
}

void stream_fence() noexcept {
#if defined(__x86_64__) || defined(__i386__)
  _mm_sfence();
#endif
}

}  // namespace calmon
