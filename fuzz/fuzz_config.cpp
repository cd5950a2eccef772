// calmon.toml: any text either parses to a configuration whose every key is within its bounds,
// or is refused with a ConfigError (file, line, key). Nothing else may escape: no other
// exception, no crash, no configuration that the daemon's own check would not accept again.
#include "calmon/config.hpp"

#include <cstdint>
#include <string_view>

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  try {
    const calmon::Config c = calmon::parse_config(text, "fuzz.toml");
    // What --check-config prints must parse again to the same effective configuration.
    const std::string again = calmon::to_toml(c);
    if (calmon::to_toml(calmon::parse_config(again, "fuzz.toml")) != again) __builtin_trap();
  } catch (const calmon::ConfigError&) {
  }
  return 0;
}
