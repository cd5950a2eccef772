// How the shared host lets both cores work right now (bench/machine.hpp's probe_host), for
// scripts that time whole commands (bench/batch_scale.sh) to print before and after their runs.
//
//   bench_host [ROUNDS]   (default 1; one line per round)
#include <cstdio>
#include <cstdlib>

#include "machine.hpp"

int main(int argc, char** argv) {
  const int rounds = argc > 1 ? std::atoi(argv[1]) : 1;
  for (int i = 0; i < rounds; ++i) std::printf("host: %s\n", calmon::bench::describe(calmon::bench::probe_host()).c_str());
  return 0;
}
