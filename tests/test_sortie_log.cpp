// Per-sortie health files: whole lines only, continuation after a restart, atomic summary.
#include "calmon/sortie_log.hpp"

#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>

namespace calmon {
namespace {

namespace fs = std::filesystem;

struct TempDir {
  fs::path path = fs::temp_directory_path() / ("calmon_test_sortie_" + std::to_string(::getpid()));
  TempDir() { fs::create_directories(path); }
  ~TempDir() { fs::remove_all(path); }
};

std::vector<std::string> lines(const fs::path& p) {
  std::ifstream in(p);
  std::vector<std::string> out;
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

TEST(SortieLog, RestartContinuesTheSortieAndRepairsACutLine) {
  TempDir t;
  fs::path dir;
  {
    SortieLog log(t.path, "lidar0", "s1", 60.0);
    EXPECT_FALSE(log.continued());
    log.health({{"n", 1}});
    log.health({{"n", 2}});
    log.alert({{"a", 1}});
    dir = log.dir();
  }
  // A crash in the middle of a write leaves a cut line.
  std::ofstream(dir / "health.jsonl", std::ios::app) << "{\"n\": 3, \"trunc";
  {
    SortieLog log(t.path, "lidar0", "s1", 60.0);
    EXPECT_TRUE(log.continued());
    log.health({{"n", 4}});
  }
  const auto h = lines(dir / "health.jsonl");
  ASSERT_EQ(h.size(), 3u);
  EXPECT_EQ(nlohmann::json::parse(h[0])["n"], 1);
  EXPECT_EQ(nlohmann::json::parse(h[2])["n"], 4);
  for (const auto& l : h) EXPECT_TRUE(nlohmann::json::accept(l)) << l;
  EXPECT_EQ(lines(dir / "alerts.jsonl").size(), 1u);
}

TEST(SortieLog, WithoutAnIdTheNewestUnfinishedSortieIsContinued) {
  TempDir t;
  std::string first;
  {
    SortieLog log(t.path, "lidar0", "", 60.0);
    first = log.id();
    log.health({{"n", 1}});
  }
  {
    SortieLog again(t.path, "lidar0", "", 60.0);
    EXPECT_EQ(again.id(), first);
    EXPECT_TRUE(again.continued());
    again.close({{"done", true}});
  }
  // A closed sortie is not continued: a new one starts (named by the time, so wait a second).
  ::sleep(1);
  SortieLog next(t.path, "lidar0", "", 60.0);
  EXPECT_NE(next.id(), first);
  EXPECT_FALSE(next.continued());
}

TEST(SortieLog, SummaryIsWrittenAtomically) {
  TempDir t;
  SortieLog log(t.path, "lidar0", "s2", 60.0);
  log.close({{"duration_s", 12.5}});
  EXPECT_TRUE(fs::exists(log.dir() / "summary.json"));
  EXPECT_FALSE(fs::exists(log.dir() / "summary.json.tmp"));
  std::ifstream in(log.dir() / "summary.json");
  EXPECT_EQ(nlohmann::json::parse(in)["duration_s"], 12.5);
}

}  // namespace
}  // namespace calmon
