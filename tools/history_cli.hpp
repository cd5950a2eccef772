// `calmon history`: the sortie database (import, list, trend, sync).
#pragma once

#include <CLI/CLI.hpp>

#include <functional>

namespace calmon {

/// Adds `history` and its subcommands to app; the returned function runs the one given (call it
/// when the history subcommand was parsed) and returns the exit code.
std::function<int()> add_history_command(CLI::App& app);

}  // namespace calmon
