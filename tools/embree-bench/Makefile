# embree_bench: Embree 3 baseline for raybench's ray files (see README.md).
# Needs Debian's libembree-dev (apt-get install -y libembree-dev).
CC ?= cc
CFLAGS ?= -O2 -Wall -Wextra -std=c11
OUT ?= ../../out/embree-bench

$(OUT)/embree_bench: embree_bench.c
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS) -o $@ $< -lembree3 -lpthread -lm

.PHONY: clean
clean:
	rm -f $(OUT)/embree_bench
