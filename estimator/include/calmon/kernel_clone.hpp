// Which compiled clone of the per-return kernels this process runs (estimator/src/dispatch.hpp).
#pragma once

#include <string_view>

namespace calmon {

/// "x86-64-v4" (AVX-512), "x86-64-v3" (AVX2, FMA) or "x86-64" (generic): the clone of the
/// per-return kernels that the loader chose for this CPU, by the same resolver the kernels' own
/// clones use; "single" where the kernels are compiled once (sanitizers, clang, not x86-64).
/// The tests run each clone by naming the one they expect (tests/kernel_clones.sh).
std::string_view kernel_clone();

}  // namespace calmon
