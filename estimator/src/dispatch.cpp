#include "calmon/kernel_clone.hpp"

#include "dispatch.hpp"

namespace calmon {
namespace {

#ifdef CALMON_CLONES_ON
// One version per clone of CALMON_CLONES, each with its own body, dispatched by g++'s function
// multiversioning: the loader picks among them by the CPU's features exactly as it picks among
// the kernels' clones (the same targets, the same resolver). Called from this unit only: a
// caller elsewhere sees only the default version's symbol.
__attribute__((target("default"))) std::string_view clone_name() { return "x86-64"; }
__attribute__((target("arch=x86-64-v3"))) std::string_view clone_name() { return "x86-64-v3"; }
__attribute__((target("arch=x86-64-v4"))) std::string_view clone_name() { return "x86-64-v4"; }
#else
std::string_view clone_name() { return "single"; }
#endif

}  // namespace

std::string_view kernel_clone() { return clone_name(); }

}  // namespace calmon
