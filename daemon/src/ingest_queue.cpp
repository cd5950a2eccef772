#include "calmon/ingest_queue.hpp"

#include <algorithm>

namespace calmon {

IngestQueue::IngestQueue(Limits limits) : limits_(limits) {}

std::size_t IngestQueue::bytes_of(const Item& it) {
  return sizeof(Item) + it.returns.capacity() * sizeof(ReturnSample);
}

bool IngestQueue::push_ins(const InsSample& s) {
  Item it;
  it.is_ins = true;
  it.ins = s;
  std::lock_guard lk(mu_);
  const bool first = items_.empty();
  bytes_ += bytes_of(it);
  items_.push_back(std::move(it));
  ++counters_.ins;
  counters_.peak_bytes = std::max(counters_.peak_bytes, bytes_);
  return first;
}

IngestQueue::Push IngestQueue::push_returns(std::vector<ReturnSample>&& batch) {
  Item it;
  it.returns = std::move(batch);
  const std::size_t n = it.returns.size(), b = bytes_of(it);
  std::lock_guard lk(mu_);
  if (n > limits_.max_returns || b > limits_.max_bytes) {
    counters_.refused_returns += n;
    return Push::refused;
  }
  if (returns_ + n > limits_.max_returns || bytes_ + b > limits_.max_bytes) {
    ++counters_.deferred;
    batch = std::move(it.returns);  // the caller keeps it
    return Push::full;
  }
  const bool first = items_.empty();
  returns_ += n;
  bytes_ += b;
  items_.push_back(std::move(it));
  ++counters_.batches;
  counters_.returns += n;
  counters_.peak_returns = std::max(counters_.peak_returns, returns_);
  counters_.peak_bytes = std::max(counters_.peak_bytes, bytes_);
  return first ? Push::queued_first : Push::queued;
}

std::deque<IngestQueue::Item> IngestQueue::take_all() {
  std::deque<Item> out;
  std::lock_guard lk(mu_);
  out.swap(items_);
  returns_ = bytes_ = 0;
  return out;
}

std::size_t IngestQueue::queued_returns() const {
  std::lock_guard lk(mu_);
  return returns_;
}

std::size_t IngestQueue::queued_items() const {
  std::lock_guard lk(mu_);
  return items_.size();
}

IngestQueue::Counters IngestQueue::counters() const {
  std::lock_guard lk(mu_);
  return counters_;
}

}  // namespace calmon
