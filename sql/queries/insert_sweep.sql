-- insert_sweep: a sweep's row; {columns} and {values} (:name of each) are filled in by Store.
INSERT INTO sweeps ({columns}) VALUES ({values})
