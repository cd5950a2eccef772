// Run-time dispatch of the per-return kernels (private to the estimator).
//
// CALMON_CLONES compiles a function three times, for generic x86-64, for x86-64-v3 (AVX2, FMA)
// and for x86-64-v4 (AVX-512), and picks one as the program loads by the CPU's feature bits, so
// the package stays a generic x86-64 binary. "arch=x86-64-v3" is chosen by features;
// "arch=haswell" would be by CPU model and is never taken on an AMD processor (it was not on
// this project's EPYC until a profile showed it). The v4 clone made the window's update 13 %
// faster on the 2-core EPYC (AMD family 26, whose AVX-512 is full width): its rank updates of
// 16 and 25 entries a column take eight doubles an instruction (README, Speed of the monitor).
// The tests run the clone of the machine they run on, and the other two under QEMU's user-mode
// emulation of CPUs without AVX-512 and without AVX (tests/kernel_clones.sh). Not under the
// sanitizers (their runtimes and clones do not mix) nor with clang.
#pragma once

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_ADDRESS__) && \
    !defined(__SANITIZE_THREAD__)
#define CALMON_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#define CALMON_CLONES_ON 1  // kernel_clone() names the clone the loader chose (dispatch.cpp)
#else
#define CALMON_CLONES
#endif

namespace calmon {

// x, in a register of its own: g++ cannot load it together with its neighbour in memory. Where
// the entries of a small vector were just stored one by one (Eigen's assignments, scalar
// loops), loading two or four at once stalls until every one of those stores has reached the
// cache (a store-forwarding stall, a dozen cycles and more); loaded one by one, each is
// forwarded from its own store.
inline double one_by_one(double x) {
  asm("" : "+x"(x));
  return x;
}

}  // namespace calmon

