// A whole file replaced at once: written to FILE.tmp, then renamed over FILE, so that a reader
// sees the old file or the new one, never half of one (the reports and the track).
#pragma once

#include <filesystem>
#include <string_view>

namespace calmon {

/// Throws std::runtime_error naming the file when it cannot be written (the temporary is removed).
void write_file_atomically(const std::filesystem::path& file, std::string_view content);

}  // namespace calmon
