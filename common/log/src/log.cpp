#include "pp/log/log.hpp"

#include <spdlog/sinks/stdout_color_sinks.h>

#include "pp/util/error.hpp"

namespace pp::log {

void init(const std::string& process_name, const std::string& level) {
  auto lvl = spdlog::level::from_str(level);
  if (lvl == spdlog::level::off && level != "off") {
    throw ConfigError("log level: expected one of trace, debug, info, warn, error, critical, off; got '" +
                      level + "'");
  }
  auto logger = spdlog::stderr_color_mt(process_name);
  logger->set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ [%n] %v");
  logger->set_level(lvl);
  logger->flush_on(spdlog::level::warn);
  spdlog::set_default_logger(logger);
}

bool RateLimiter::admit(int64_t now_ns) noexcept {
  if (now_ns - last_ns_ >= period_ns_) {
    last_ns_ = now_ns;
    last_suppressed_ = suppressed_;
    suppressed_ = 0;
    return true;
  }
  ++suppressed_;
  return false;
}

}  // namespace pp::log
